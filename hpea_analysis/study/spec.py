"""The study file: what to run, over which factors, with which noise, how many times.

A study file is TOML::

    name = "small"                 # the study's name (its folder under studies/)
    description = "..."
    seed = 20261214                # study seed: every run's seed derives from it and its index
    runs = 4                       # random draws per grid point (1 when every factor is a grid)
    controllers = ["mpc2", "mpc3", "linear"]   # registry names
    params = "plant.toml"          # optional: nominal plant and controller tables (hpea params)

    [scenario]
    base = "paper"                 # "paper", "identified" (scenarios/paper_identified.toml),
                                   # "matching_set" (studies/paper_matching_set.toml), or a path
    time_scale = 0.05              # optional: every duration x factor (short studies)

    [settings.mpc2]                # optional: settings overrides, on top of the params file's [mpc2]
    N_p = 10

    [factors.scenario.scale]       # scenario factors: scale, step_scale, sine<F>hz_amp_m
    grid = [0.5, 1.0]
    [factors.plant.m_L]            # plant factors: any numeric field of Params
    dist = "normal"                # normal (mean, sigma), uniform / loguniform (lower, upper)
    mean = 10.0
    sigma = 1.0
    lower = 8.0                    # optional bounds of a normal (truncated: redrawn)
    upper = 12.0

    [noise]                        # what the controllers see (hpea_analysis.study.noise)
    position_sigma_m = 1e-5
    pressure_sigma_Pa = 500.0
    encoder_resolution_m = 1e-5
    delay_samples = 1

Optional top-level switches: ``lower_bound = false`` skips each case's certified lower bound
(default on); ``achievable = true`` computes each case's achievable reference (default off:
minutes of IPOPT per case) (both :mod:`hpea_analysis.study.bounds`); ``requirements = true``
(the shipped set) or ``requirements = "FILE.toml"`` monitors the STL requirements on every run
(:mod:`hpea_analysis.study.robustness`; seconds per run).

With ``base = "matching_set"`` every member of the identified trajectory's matching set
(``hpea identify``) is a scenario of its own; the factor ``[factors.scenario.member]`` with
``grid = "all"`` (or a list of member indices) runs each as a case (the scenario factors
``scale``, ``step_scale``, ``sine<F>hz_amp_m`` then apply to the member's trajectory).

A factor is a grid (``grid = [...]``), a fixed value (``value = x``) or a distribution. The
controllers are built on the *nominal* plant (the params file) and run on the drawn plant:
model-plant mismatch. Every bad field raises :class:`StudyError` (one line naming the field,
``hpea: error: ...``, exit 2) before anything runs.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from hpea_analysis.analysis.prediction import check_settings_model
from hpea_analysis.params import HPEAInputError, Params, read_toml

__all__ = ["StudyError", "Factor", "NoiseSpec", "StudySpec", "load_study", "study_from_mapping",
           "SCENARIO_FACTOR_PATTERN", "DISTRIBUTIONS", "REPO_ROOT"]

#: The repository root (for ``base = "identified"`` and the shipped studies).
REPO_ROOT = Path(__file__).resolve().parents[2]
IDENTIFIED_SCENARIO = REPO_ROOT / "scenarios" / "paper_identified.toml"
#: The identified trajectory's matching set (``base = "matching_set"``; ``hpea identify``).
MATCHING_SET = REPO_ROOT / "studies" / "paper_matching_set.toml"

DISTRIBUTIONS = ("normal", "uniform", "loguniform")

#: Scenario factors: ``scale`` (every position), ``step_scale`` (step targets only),
#: ``sine<F>hz_amp_m`` (the amplitude [m] of every sine of frequency F Hz).
SCENARIO_FACTOR_PATTERN = re.compile(r"^(scale|step_scale|member|sine(\d+(?:\.\d+)?)hz_amp_m)$")

_TOP = {"name", "description", "seed", "runs", "controllers", "params", "scenario", "settings",
        "factors", "noise", "lower_bound", "achievable", "requirements"}
_MAX_RUNS = 1_000_000
_PLANT_FIELDS = {f.name for f in fields(Params) if isinstance(f.default, float)}


class StudyError(HPEAInputError):
    """An invalid study file (one-line message naming the field and the value)."""


def _real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Factor:
    """One factor of a study.

    Parameters
    ----------
    group : {"scenario", "plant"}
    name : str
        A scenario factor (:data:`SCENARIO_FACTOR_PATTERN`) or a :class:`Params` field.
    kind : {"grid", "value", "normal", "uniform", "loguniform"}
    values : tuple of float
        The grid (``grid``) or the one value (``value``).
    mean, sigma : float
        Of a normal [unit of the field].
    lower, upper : float
        Bounds of a uniform / log-uniform, optional truncation of a normal (NaN: none).
    """

    group: str
    name: str
    kind: str
    values: tuple = ()
    mean: float = math.nan
    sigma: float = math.nan
    lower: float = math.nan
    upper: float = math.nan

    @property
    def is_grid(self) -> bool:
        return self.kind in ("grid", "value")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"group": self.group, "name": self.name, "kind": self.kind}
        if self.is_grid:
            d["values"] = list(self.values)
        else:
            for k in ("mean", "sigma", "lower", "upper"):
                v = getattr(self, k)
                if not math.isnan(v):
                    d[k] = v
        return d


@dataclass(frozen=True)
class NoiseSpec:
    """What the controllers' sensors add (:mod:`hpea_analysis.study.noise`).

    Parameters
    ----------
    position_sigma_m : float
        Standard deviation of white Gaussian position noise [m].
    pressure_sigma_Pa : float
        Standard deviation of white Gaussian noise on each chamber pressure [Pa].
    encoder_resolution_m : float
        Encoder quantization step of the position [m] (0: none).
    delay_samples : int
        Measurement delay in controller samples (the controller sees the measurement of
        ``delay_samples`` of its periods ago).
    """

    position_sigma_m: float = 0.0
    pressure_sigma_Pa: float = 0.0
    encoder_resolution_m: float = 0.0
    delay_samples: int = 0

    @property
    def active(self) -> bool:
        return (self.position_sigma_m > 0 or self.pressure_sigma_Pa > 0
                or self.encoder_resolution_m > 0 or self.delay_samples > 0)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class StudySpec:
    """A validated study file.

    ``scenario`` is the base :class:`~hpea_analysis.sim.scenarios.Scenario` (time scale
    applied); ``nominal`` the nominal plant the controllers are built on; ``settings`` the
    settings object of each controller.
    """

    name: str
    description: str
    seed: int
    runs: int
    controllers: tuple
    settings: Mapping[str, Any]
    nominal: Params
    scenario: Any
    scenario_base: str
    factors: tuple
    noise: NoiseSpec
    source: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    #: With ``scenario_base = "matching_set"``: each member's trajectory (``member`` factor).
    members: tuple = ()
    #: Compute each case's certified lower bound on the RMSE (``lower_bound = false`` skips it).
    lower_bound: bool = True
    #: Compute each case's achievable reference (``achievable = true``; minutes per case).
    achievable: bool = False
    #: The requirement set monitored on every run (``requirements = ...``), or None.
    requirements: Any = None

    @property
    def grid_factors(self) -> tuple:
        return tuple(f for f in self.factors if f.is_grid)

    @property
    def random_factors(self) -> tuple:
        return tuple(f for f in self.factors if not f.is_grid)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (what the store records about the study)."""
        return {"name": self.name, "description": self.description, "seed": self.seed,
                "runs": self.runs, "controllers": list(self.controllers),
                "settings": {n: s.to_dict() for n, s in self.settings.items()},
                "nominal": self.nominal.to_dict(), "scenario": self.scenario.to_mapping(),
                "scenario_base": self.scenario_base,
                "factors": [f.to_dict() for f in self.factors], "noise": self.noise.to_dict(),
                **({"members": len(self.members)} if self.members else {}),
                **({"requirements": self.requirements.to_dict()} if self.requirements else {})}


def load_study(path: str | Path) -> StudySpec:
    """Read and validate a study file (:class:`StudyError` on any bad field)."""
    path = Path(path)
    data = read_toml(path, StudyError, "study file")
    return study_from_mapping(data, origin=str(path), folder=path.parent)


def header_fields(data: Mapping[str, Any], origin: str, keys, err) -> tuple[str, str, int]:
    """The keys every study or tuning file shares: no key outside ``keys``, ``name`` (default:
    the file's stem), ``description`` and the required non-negative integer ``seed``.
    ``err(msg)`` makes the one-line error to raise."""
    for k in data:
        if k not in keys:
            raise err(f"unknown key {k!r} (keys: {', '.join(sorted(keys))})")
    name = data.get("name", Path(origin).stem)
    if not isinstance(name, str) or not re.match(r"^[A-Za-z0-9_.-]+$", name):
        raise err(f"name = {name!r}: expected letters, digits, '_', '-', '.'")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise err(f"description = {description!r}: expected a string")
    seed = data.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise err(f"seed = {seed!r}: expected a non-negative integer (the seed is required)")
    return name, description, seed


def config_and_controllers(data: Mapping[str, Any], folder: Path, err):
    """The ``params`` file (the nominal plant and the controllers' settings, read by
    :func:`~hpea_analysis.control.config.load_config`) and the ``controllers`` list (registry
    names, none repeated) shared by study and tuning files: ``(config, names, registered)``."""
    from hpea_analysis.control.registry import registered_names
    from hpea_analysis.control.config import load_config

    ppath = data.get("params")
    if ppath is not None and not isinstance(ppath, str):
        raise err(f"params = {ppath!r}: expected a path")
    try:
        config = load_config(None if ppath is None else _resolve(ppath, folder))
    except HPEAInputError as exc:
        raise err(f"params: {exc}") from None
    ctrls = data.get("controllers")
    known = registered_names()
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise err(f"controllers = {ctrls!r}: expected a non-empty list of names ({', '.join(known)})")
    if len(set(ctrls)) != len(ctrls):
        raise err(f"controllers = {ctrls!r}: a name is repeated")
    return config, ctrls, known


def study_from_mapping(data: Mapping[str, Any], origin: str = "study",
                       folder: Path | None = None) -> StudySpec:
    """Validate a study document (see the module docstring for its form)."""
    from hpea_analysis.control.settings import settings_from_mapping

    folder = Path(".") if folder is None else folder

    def err(msg):
        return StudyError(f"{origin}: {msg}")

    name, description, seed = header_fields(data, origin, _TOP, err)
    lower = data.get("lower_bound", True)
    if not isinstance(lower, bool):
        raise err(f"lower_bound = {lower!r}: expected true or false")
    ach = data.get("achievable", False)
    if not isinstance(ach, bool):
        raise err(f"achievable = {ach!r}: expected true or false (true computes each case's "
                  "achievable reference, minutes per case)")
    requirements = _requirements(data.get("requirements", False), folder, err)
    runs = data.get("runs", 1)
    if not isinstance(runs, int) or isinstance(runs, bool) or not 1 <= runs <= _MAX_RUNS:
        raise err(f"runs = {runs!r}: expected an integer in [1, {_MAX_RUNS}]")

    # the nominal plant and the controllers' settings
    config, ctrls, known = config_and_controllers(data, folder, err)
    for c in ctrls:
        if c not in known:
            raise err(f"controllers: unknown controller {c!r} (registered: {', '.join(known)})")
    over = data.get("settings", {})
    if not isinstance(over, Mapping):
        raise err(f"settings = {over!r}: expected tables [settings.NAME]")
    settings = {}
    for c in ctrls:
        base = config.settings.get(c)
        table = over.get(c, {})
        if not isinstance(table, Mapping):
            raise err(f"settings.{c} = {table!r}: expected a table")
        if base is None:
            if table:
                raise err(f"settings.{c}: controller {c!r} takes no settings")
            settings[c] = None
            continue
        try:
            s = settings_from_mapping(type(base), table, base=base)
            if hasattr(s, "check_against"):
                s.check_against(config.params)
            check_settings_model(s, config.params)
        except HPEAInputError as exc:
            raise err(f"settings.{c}: {exc}") from None
        settings[c] = s
    for c in over:
        if c not in ctrls:
            raise err(f"settings.{c}: {c!r} is not one of the study's controllers {ctrls}")

    scenario, base_name = _scenario(data.get("scenario", {}), folder, err)
    members = _members(float(data.get("scenario", {}).get("time_scale", 1.0)), err) \
        if base_name == "matching_set" else ()
    ftab = data.get("factors", {})
    factors = _factors(_all_members(ftab, len(members)), err)
    _check_members(factors, base_name, len(members), err)
    noise = _noise(data.get("noise", {}), err)
    return StudySpec(name=name, description=description, seed=int(seed), runs=int(runs),
                     controllers=tuple(ctrls), settings=settings, nominal=config.params,
                     scenario=scenario, scenario_base=base_name, factors=factors, noise=noise,
                     source=origin, members=members, lower_bound=lower,
                     achievable=ach, requirements=requirements)


def _requirements(value, folder: Path, err):
    """``requirements = true`` (the shipped set), a requirement file (relative to the study
    file) or false: the :class:`~hpea_analysis.analysis.requirements.RequirementSet` or None."""
    from hpea_analysis.analysis.requirements import default_requirements, load_requirements

    if value is False:
        return None
    try:
        if value is True:
            return default_requirements()
        if isinstance(value, str) and value:
            return load_requirements(_resolve(value, folder))
    except HPEAInputError as exc:
        raise err(f"requirements: {exc}") from None
    raise err(f"requirements = {value!r}: expected true (the shipped set), false or a requirement "
              "file")


def matching_set_members(path: Path = MATCHING_SET, err=StudyError) -> list[dict]:
    """The members of a matching set file (``hpea identify``), smallest misfit first: each a
    mapping with the family parameters (:data:`hpea_analysis.sim.family.FAMILY_PARAMETERS`)."""
    members = read_toml(path, err, "matching set").get("member", [])
    if not isinstance(members, list) or not members:
        raise err(f"{path}: no [[member]] tables")
    return members


def _members(time_scale: float, err) -> tuple:
    """Each member's trajectory (``[scenario] time_scale`` applied, as to the base)."""
    from hpea_analysis.sim.family import FAMILY_PARAMETERS, family_scenario

    out = []
    for k, mem in enumerate(matching_set_members(MATCHING_SET, lambda m: err(f"scenario.base: {m}"))):
        try:
            sc = family_scenario({n: mem[n] for n in FAMILY_PARAMETERS}, name=f"member:{k}")
        except (KeyError, HPEAInputError) as exc:
            raise err(f"scenario.base: matching set member {k}: {exc}") from None
        out.append(sc)
    if time_scale != 1.0:
        out = [sc.time_scaled(time_scale) for sc in out]
    return tuple(out)


def _all_members(ftab, n: int):
    """``[factors.scenario.member] grid = "all"`` as the list of every member index."""
    if isinstance(ftab, Mapping) and isinstance(ftab.get("scenario"), Mapping):
        spec = ftab["scenario"].get("member")
        if isinstance(spec, Mapping) and spec.get("grid") == "all" and n:
            return {**ftab, "scenario": {**ftab["scenario"], "member": {**spec, "grid": list(range(n))}}}
    return ftab


def _check_members(factors, base_name: str, n: int, err) -> None:
    for f in factors:
        if f.group != "scenario" or f.name != "member":
            continue
        where = "factors.scenario.member"
        if base_name != "matching_set":
            raise err(f"{where}: needs [scenario] base = \"matching_set\" (got {base_name!r})")
        if not f.is_grid:
            raise err(f"{where}: expected grid = \"all\" or a list of member indices")
        bad = [v for v in f.values if not (v == int(v) and 0 <= v < n)]
        if bad:
            raise err(f"{where}.grid: {bad[0]!r} is not a member index (0 .. {n - 1})")


def _resolve(p: str, folder: Path) -> Path:
    q = Path(p)
    if q.is_absolute():
        return q
    for root in (folder, Path.cwd(), REPO_ROOT):
        if (root / q).exists():
            return root / q
    return folder / q


def _scenario(tab, folder: Path, err):
    from hpea_analysis.sim.scenarios import load_scenario, paper_scenario

    if not isinstance(tab, Mapping):
        raise err(f"scenario = {tab!r}: expected a table [scenario]")
    for k in tab:
        if k not in ("base", "time_scale"):
            raise err(f"scenario.{k}: unknown key (keys: base, time_scale)")
    base = tab.get("base", "paper")
    if not isinstance(base, str):
        raise err(f"scenario.base = {base!r}: expected 'paper', 'identified', 'matching_set' or a path")
    try:
        if base == "paper":
            sc = paper_scenario()
        elif base in ("identified", "matching_set"):  # the matching set's best member
            sc = load_scenario(IDENTIFIED_SCENARIO)
        else:
            sc = load_scenario(_resolve(base, folder))
    except HPEAInputError as exc:
        raise err(f"scenario.base: {exc}") from None
    ts = tab.get("time_scale", 1.0)
    if not (_real(ts) and ts > 0):
        raise err(f"scenario.time_scale = {ts!r}: expected a positive number")
    if ts != 1.0:
        sc = sc.time_scaled(float(ts))
    return sc, base


def _factors(tab, err) -> tuple:
    if not isinstance(tab, Mapping):
        raise err(f"factors = {tab!r}: expected tables [factors.scenario.NAME], [factors.plant.NAME]")
    out = []
    for group, entries in tab.items():
        if group not in ("scenario", "plant"):
            raise err(f"factors.{group}: unknown group (groups: scenario, plant)")
        if not isinstance(entries, Mapping):
            raise err(f"factors.{group} = {entries!r}: expected tables")
        for name, spec in entries.items():
            where = f"factors.{group}.{name}"
            if group == "scenario" and not SCENARIO_FACTOR_PATTERN.match(name):
                raise err(f"{where}: unknown scenario factor (scale, step_scale, member, sine<F>hz_amp_m)")
            if group == "plant" and name not in _PLANT_FIELDS:
                raise err(f"{where}: not a numeric plant parameter (see `hpea params`)")
            out.append(_factor(group, name, spec, where, err))
    return tuple(out)


def _factor(group, name, spec, where, err) -> Factor:
    if not isinstance(spec, Mapping):
        raise err(f"{where} = {spec!r}: expected a table (grid, value or dist)")
    if "grid" in spec:
        if set(spec) != {"grid"}:
            raise err(f"{where}: a grid takes only 'grid' (got {sorted(spec)})")
        g = spec["grid"]
        if not isinstance(g, list) or not g or not all(_real(v) for v in g):
            raise err(f"{where}.grid = {g!r}: expected a non-empty list of finite numbers")
        return Factor(group, name, "grid", tuple(float(v) for v in g))
    if "value" in spec:
        if set(spec) != {"value"} or not _real(spec["value"]):
            raise err(f"{where}: expected value = <finite number> alone (got {dict(spec)!r})")
        return Factor(group, name, "value", (float(spec["value"]),))
    dist = spec.get("dist")
    if dist not in DISTRIBUTIONS:
        raise err(f"{where}.dist = {dist!r}: expected grid, value or dist in {list(DISTRIBUTIONS)}")
    allowed = {"dist", "mean", "sigma", "lower", "upper"} if dist == "normal" else {"dist", "lower", "upper"}
    for k in spec:
        if k not in allowed:
            raise err(f"{where}.{k}: not a field of a {dist} distribution ({', '.join(sorted(allowed))})")
    for k in allowed - {"dist"}:
        if k in spec and not _real(spec[k]):
            raise err(f"{where}.{k} = {spec[k]!r}: expected a finite number")
    lo, hi = float(spec.get("lower", math.nan)), float(spec.get("upper", math.nan))
    if dist == "normal":
        for k in ("mean", "sigma"):
            if k not in spec:
                raise err(f"{where}: a normal needs {k}")
        if not spec["sigma"] > 0:
            raise err(f"{where}.sigma = {spec['sigma']!r}: must be > 0")
        if group == "scenario" and (math.isnan(lo) or math.isnan(hi)):
            raise err(f"{where}: a scenario factor's normal needs lower and upper (the stroke)")
        if not math.isnan(lo) and not math.isnan(hi) and not lo < hi:
            raise err(f"{where}: lower = {lo!r} must be < upper = {hi!r}")
        if not (math.isnan(lo) or lo < spec["mean"]) or not (math.isnan(hi) or spec["mean"] < hi):
            raise err(f"{where}: mean = {spec['mean']!r} must lie inside (lower, upper)")
        return Factor(group, name, "normal", mean=float(spec["mean"]), sigma=float(spec["sigma"]),
                      lower=lo, upper=hi)
    if math.isnan(lo) or math.isnan(hi):
        raise err(f"{where}: a {dist} needs lower and upper")
    if not lo < hi:
        raise err(f"{where}: lower = {lo!r} must be < upper = {hi!r}")
    if dist == "loguniform" and not lo > 0:
        raise err(f"{where}.lower = {lo!r}: a loguniform needs lower > 0")
    return Factor(group, name, dist, lower=lo, upper=hi)


def _noise(tab, err) -> NoiseSpec:
    if not isinstance(tab, Mapping):
        raise err(f"noise = {tab!r}: expected a table [noise]")
    names = {f.name for f in fields(NoiseSpec)}
    for k, v in tab.items():
        if k not in names:
            raise err(f"noise.{k}: unknown key (keys: {', '.join(sorted(names))})")
        if k == "delay_samples":
            if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 100:
                raise err(f"noise.delay_samples = {v!r}: expected an integer in [0, 100]")
        elif not (_real(v) and v >= 0):
            raise err(f"noise.{k} = {v!r}: expected a finite number >= 0")
    return NoiseSpec(**{k: (int(v) if k == "delay_samples" else float(v)) for k, v in tab.items()})
