"""The physical limit of a scenario: the bracket [certified lower bound, achievable].

No controller that stays off the end stops can track ``scenario`` better than the lower bound of
:mod:`hpea_analysis.analysis.limits`; the achievable reference of
:mod:`hpea_analysis.analysis.achievable` is a tracking the plant does reach with the future
known. A controller's distance to the limit is its RMSE over each end of the bracket.

``python -m hpea_analysis.analysis.physical_limit --out studies/physical_limit`` (``make
limits``) writes one record per shipped scenario, which the report reads.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path

from hpea_analysis.files import json_clean
from hpea_analysis.params import TABLE1, Params

__all__ = ["scenario_digest", "physical_limit", "distance", "SHIPPED_SCENARIOS", "load_records",
           "RECORDS_FOLDER"]

_ROOT = Path(__file__).resolve().parents[2]
#: The scenarios whose limit is shipped (files relative to the repository).
SHIPPED_SCENARIOS = ("scenarios/paper.toml", "scenarios/paper_identified.toml",
                     "scenarios/paper_identified_v1.toml")
#: Where the records are shipped.
RECORDS_FOLDER = _ROOT / "studies" / "physical_limit"


def scenario_digest(scenario, params: Params = TABLE1) -> str:
    """SHA-256 of a scenario's mapping and the plant: a record applies to exactly these."""
    doc = {"scenario": scenario.to_mapping(), "plant": params.to_dict()}
    blob = json.dumps(json_clean(doc), sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def physical_limit(scenario, params: Params = TABLE1, *, achievable: bool = True,
                   contact: bool = True, progress=None) -> dict:
    """The bracket of ``scenario``: the lower bound (runs off the end stops), the contact-valid
    bound (``contact``), the achievable reference (``achievable``), as JSON-ready dicts."""
    from hpea_analysis.analysis.limits import lower_bound

    rec = {"scenario": scenario.name, "digest": scenario_digest(scenario, params),
           "lower_bound": lower_bound(scenario, params).to_dict()}
    if contact:
        rec["lower_bound_contact"] = lower_bound(
            scenario, params, tightenings=("fp_rate", "stroke")).to_dict()
    if achievable:
        from hpea_analysis.analysis.achievable import achievable as _achievable

        rec["achievable"] = _achievable(scenario, params, progress=progress).to_dict()
    return rec


def distance(rmse_mm: float, rec: dict | None) -> dict:
    """A run's distance to the limit of its scenario's record: RMSE / lower bound and RMSE /
    achievable (NaN where the record lacks that end)."""
    def ratio(key):
        if not rec or key not in rec or rec[key].get("error"):
            return math.nan
        v = float(rec[key]["rmse_mm"])
        return rmse_mm / v if v > 0 and math.isfinite(v) else math.nan

    return {"over_lower_bound": ratio("lower_bound"), "over_achievable": ratio("achievable")}


def load_records(folder: Path = RECORDS_FOLDER) -> dict[str, dict]:
    """The shipped records by digest (empty when none were written)."""
    out = {}
    for f in sorted(Path(folder).glob("*.json")):
        try:
            rec = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # a damaged record is not a record; the report says the limit is missing
        if isinstance(rec, dict) and "digest" in rec:
            out[rec["digest"]] = {**rec, "file": f.name}
    return out


def _main(argv=None) -> int:
    from hpea_analysis.files import write_json
    from hpea_analysis.sim.scenarios import load_scenario

    ap = argparse.ArgumentParser(prog="python -m hpea_analysis.analysis.physical_limit",
                                 description="write the physical-limit records of the shipped scenarios")
    ap.add_argument("--out", type=Path, default=RECORDS_FOLDER)
    ap.add_argument("scenarios", nargs="*", type=Path,
                    default=[_ROOT / s for s in SHIPPED_SCENARIOS])
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for path in args.scenarios:
        sc = load_scenario(path)
        print(f"{path.name}: bounds and achievable reference ...", file=sys.stderr, flush=True)
        rec = physical_limit(sc, progress=True)
        rec["scenario_file"] = str(Path(path).resolve().relative_to(_ROOT)) \
            if Path(path).resolve().is_relative_to(_ROOT) else str(path)
        write_json(args.out / (Path(path).stem + ".json"), rec)
        print(f"  lower bound {rec['lower_bound']['rmse_mm']:.2f} mm (off the stops), "
              f"{rec['lower_bound_contact']['rmse_mm']:.2f} mm (contact-valid), achievable "
              f"{rec['achievable']['rmse_mm']:.2f} mm", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
