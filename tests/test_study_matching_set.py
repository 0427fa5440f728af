"""The study of the identified trajectory's matching set (issue 17 item 4 on the study engine):
the scenario source `base = "matching_set"`, its `member` factor, and their one-line errors."""

from __future__ import annotations

import pytest
# ---------------------------------------------------------------------------- the matching set (issue 17)

def test_matching_set_study_runs_every_member():
    """``base = "matching_set"`` with ``member`` grid "all": one case per member of the shipped
    matching set (``[meta] n_members`` of studies/paper_matching_set.toml: the admissible set of
    the wide family), each run on that member's own trajectory (the family scenario of its
    parameters)."""
    from hpea_analysis.params import read_toml
    from hpea_analysis.sim.family import family_scenario, member_theta
    from hpea_analysis.study.plan import plan
    from hpea_analysis.study.spec import MATCHING_SET, REPO_ROOT, load_study

    meta = read_toml(MATCHING_SET, ValueError, "matching set")
    n = meta["meta"]["n_members"]
    spec = load_study(REPO_ROOT / "studies" / "matching_set.toml")
    assert len(spec.members) == n == len(meta["member"]) >= 1
    runs = plan(spec)
    assert len(runs) == 4 * n and len({r.key for r in runs}) == 4 * n
    k = min(17, n - 1)
    mine = [r for r in runs if r.factors == {"scenario.member": float(k)}]
    assert [r.controller for r in mine] == ["mpc1", "mpc2", "mpc3", "linear"]
    theta = member_theta(meta["member"][k])
    assert mine[0].scenario.segments == family_scenario(theta).segments


def _n_members() -> int:
    from hpea_analysis.params import read_toml
    from hpea_analysis.study.spec import MATCHING_SET

    return len(read_toml(MATCHING_SET, ValueError, "matching set")["member"])


_N = _n_members()


@pytest.mark.parametrize("doc, match", [
    ({"scenario": {"base": "paper"}, "factors": {"scenario": {"member": {"grid": [0]}}}},
     r"factors.scenario.member: needs \[scenario\] base = \"matching_set\" \(got 'paper'\)$"),
    ({"scenario": {"base": "matching_set"}, "factors": {"scenario": {"member": {"grid": [_N]}}}},
     rf"factors.scenario.member.grid: {_N}.0 is not a member index \(0 .. {_N - 1}\)$"),
    ({"scenario": {"base": "matching_set"}, "factors": {"scenario": {"member": {"grid": [1.5]}}}},
     r"factors.scenario.member.grid: 1.5 is not a member index"),
    ({"scenario": {"base": "matching_set"}, "factors": {"scenario": {"member": {"dist": "uniform", "lower": 0, "upper": 3}}}},
     r"factors.scenario.member: expected grid = \"all\" or a list of member indices$"),
])
def test_matching_set_member_factor_judged_on_one_line(doc, match):
    from hpea_analysis.study.spec import StudyError, study_from_mapping

    base = {"name": "ms", "seed": 1, "controllers": ["linear"]}
    with pytest.raises(StudyError, match=match):
        study_from_mapping({**base, **doc}, origin="ms.toml")
