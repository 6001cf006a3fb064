"""Hydra / OmegaConf config handling: structured schemas for the config groups and builders.

Every group of ``conf/`` but ``logger`` (whose keys go to the TorchRL logger) is checked against a
structured config built from the library's own frozen dataclasses (so a wrong type or an unknown
key fails with OmegaConf's ``full_key``), then the dataclass itself checks values (ranges,
lengths). Either way the error is a ``ValueError`` that names the offending key, e.g.
``sea_state.hs_m must be >= 0, got -1.0``.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from oceandiv.checks import SEED_RANGE, field_types, is_real, whole_floats_as_ints
from oceandiv.control.autopilot import CONTROLLERS, with_physics_dt
from oceandiv.physics.ocean import SeaState

__all__ = ["CONF_DIR", "compose_config", "set_threads", "resolve_device", "to_dict", "sea_state_from_cfg", "controller_from_cfg", "check_against", "time_hidden_of",
           "group_overrides", "RUN_INDEPENDENT_KEYS", "config_differences", "config_get", "config_set",
           "config_pop", "under", "int_setting", "float_setting", "bool_setting", "names_setting",
           "run_seed", "seed_setting", "refuse_multirun", "EVAL_SEED_OFFSET", "path_setting", "TOP_LEVEL_KEYS",
           "check_top_level_keys"]

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
"""The repository's ``conf/`` directory (for ``hydra.initialize_config_dir``)."""


def _hydra_run_dir(resume: str | None, fresh: str, stamp: str) -> str:
    """``hydra.run.dir`` of ``recipes/train.py`` (``conf/config.yaml``): ``fresh`` for a new run; for
    ``resume=<run>/checkpoints/<name>`` the invocation's Hydra files go to ``<run>/resumes/<stamp>``,
    beside the run it continues (a fresh-run folder would be named after the command line's defaults,
    not the run's). A path that is no run's checkpoint keeps ``fresh``: train.py then refuses it by name."""
    from oceandiv.training.checkpoint import CheckpointError, run_dir_of

    if not resume:
        return fresh
    try:
        return str(run_dir_of(str(resume)) / "resumes" / stamp)
    except CheckpointError:
        return fresh


if not OmegaConf.has_resolver("oceandiv_run_dir"):
    OmegaConf.register_new_resolver("oceandiv_run_dir", _hydra_run_dir)


def to_dict(cfg: Mapping[str, Any] | DictConfig | None) -> dict:
    """A plain, resolved dict from a DictConfig or mapping (None -> {})."""
    if cfg is None:
        return {}
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)


#: The top-level keys of a training run's config (``conf/config.yaml``: its groups and settings).
TOP_LEVEL_KEYS = ("threads", "seed", "device", "resume", "run_dir", "train", "eval", "record", "sea_state",
                  "controller", "env", "agent", "logger", "collector")


def check_top_level_keys(cfg: Mapping[str, Any]) -> None:
    """``ValueError`` naming an unknown top-level key of a run's config: Hydra's ``+`` / ``++`` add keys
    unchecked, so a misspelt ``++trian.episodes=3`` would train the default 300 episodes."""
    unknown = sorted(set(cfg) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise ValueError(f"unknown top-level config key(s) {unknown} (a typo? allowed: {list(TOP_LEVEL_KEYS)})")


def check_recipe_keys(cfg: Mapping[str, Any], config_name: str) -> None:
    """``ValueError`` naming a top-level key of a recipe's composed ``cfg`` that ``conf/<config_name>.yaml``
    does not define (its keys, its defaults' keys and the groups of its defaults list, e.g. an
    optional ``sea_state``): ``+stage=fig4`` or ``+n_auvs=4`` would otherwise be taken without a word
    and the recipe run with its defaults."""
    from omegaconf import OmegaConf

    allowed = set(compose_config([], config_name=config_name))

    def groups(name: str) -> set[str]:  # the groups of a config's defaults list, its parents' included
        found: set[str] = set()
        for entry in OmegaConf.to_container(OmegaConf.load(CONF_DIR / f"{name}.yaml")).get("defaults", []):
            if isinstance(entry, str) and entry != "_self_" and (CONF_DIR / f"{entry}.yaml").is_file():
                found |= groups(entry)
            elif isinstance(entry, dict):
                for key in entry:
                    if not key.startswith("override "):
                        group = key.removeprefix("optional ")
                        found.add(group.split("@", 1)[1] if "@" in group else group)
        return found

    allowed |= groups(config_name)
    unknown = sorted(set(cfg) - allowed)
    if unknown:
        raise ValueError(f"unknown top-level key(s) {unknown} for conf/{config_name}.yaml (a typo, or another "
                         f"recipe's key? allowed: {sorted(allowed)})")


#: Config keys that do not change what a training run computes, its length aside: two runs whose
#: configs differ only there are the same run (a reproduction reuses it; ``resume`` may change them).
#: ``threads``, ``agent.diffusion.compile`` and ``env.compile_physics`` change only float rounding
#: (and so, over a long run, the exact numbers, as a rerun on another machine does), not the
#: computation.
RUN_INDEPENDENT_KEYS = ("train.progress", "train.episodes", "train.checkpoint_every", "eval", "record", "resume",
                        "run_dir", "threads", "logger", "agent.diffusion.compile", "env.compile_physics")


def config_get(cfg: Mapping[str, Any], dotted: str, default: Any = None) -> Any:
    """``cfg["a"]["b"]`` for ``dotted = "a.b"`` (``default`` where a level is missing)."""
    node: Any = cfg
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return default
        node = node[part]
    return node


def under(key: str, prefixes: Sequence[str]) -> bool:
    """Whether dotted ``key`` is one of ``prefixes`` or lies under one (``train.episodes`` under ``train``)."""
    return any(key == p or key.startswith(p + ".") for p in prefixes)


def config_pop(cfg: dict, dotted: str) -> None:
    """Remove ``cfg["a"]["b"]`` for ``dotted = "a.b"`` if it is there."""
    *parents, last = dotted.split(".")
    node: Any = cfg
    for part in parents:
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(node, dict):
        node.pop(last, None)


def config_set(cfg: dict, dotted: str, value: Any) -> None:
    """``cfg["a"]["b"] = value`` for ``dotted = "a.b"``, creating missing levels."""
    *parents, last = dotted.split(".")
    for part in parents:
        cfg = cfg.setdefault(part, {})
    cfg[last] = value


#: Keys added after runs were saved, with the value their absence means (what the code did before
#: the key existed): a saved config without one equals a config that sets it to that value.
ABSENT_MEANS = {"agent.diffusion.ddim_eta": 0.0, "env.hold_when_stopped": False}


def config_differences(a: Mapping[str, Any], b: Mapping[str, Any],
                       ignore: Sequence[str] = RUN_INDEPENDENT_KEYS) -> list[str]:
    """The dotted keys at which configs ``a`` and ``b`` differ (a key missing on one side counts,
    unless :data:`ABSENT_MEANS` gives the other side's value for its absence), leaving out the
    ``ignore`` keys and everything under them."""

    def walk(x: Any, y: Any, prefix: str) -> list[str]:
        if isinstance(x, Mapping) and isinstance(y, Mapping):
            out = []
            for k in sorted(set(x) | set(y), key=str):
                key = f"{prefix}.{k}" if prefix else str(k)
                if under(key, ignore):
                    continue
                if k in x and k in y:
                    out += walk(x[k], y[k], key)
                elif key not in ABSENT_MEANS or (x[k] if k in x else y[k]) != ABSENT_MEANS[key]:
                    out.append(key)
            return out
        return [] if x == y else [prefix or "<root>"]

    return walk(to_dict(a), to_dict(b), "")


def group_overrides(cfg: Mapping[str, Any] | DictConfig, groups: Sequence[str] = ("sea_state", "controller")) -> dict:
    """The config groups set in ``cfg`` (``group -> resolved dict``), e.g. a recipe's ``sea_state=ves``
    that replaces a checkpoint's own when loading it (``load_trained_agent(overrides=...)``)."""
    return {k: to_dict(cfg[k]) for k in groups if cfg.get(k) is not None}


def check_against(schema: type, cfg: Mapping[str, Any], group: str) -> dict:
    """Merge ``cfg`` into the structured config of dataclass ``schema``; return a plain dict.

    Raises ValueError naming ``group.<key>`` for unknown keys and wrong types (a bool field takes only
    true / false, not 2 or ``yes``). A whole float for an integer field (``2e5`` on the command
    line, which Hydra reads as a float) is taken as that integer; ``2.5`` is refused."""
    values = whole_floats_as_ints(schema, dict(to_dict(cfg)))
    init = {f.name for f in dataclasses.fields(schema) if f.init}
    if internal := sorted(k for k in values if k not in init and k in {f.name for f in dataclasses.fields(schema)}):
        # the merge would take a derived (init=False) field and the result drop it without a word
        raise ValueError(f"{group}.{internal[0]} is derived, not a setting (allowed keys: {sorted(init)})")
    hints = field_types(schema)
    for name, v in values.items():
        # OmegaConf would read 2, "yes" or "off" as a bool
        if hints.get(name) is bool and not isinstance(v, bool):
            raise ValueError(f"{group}.{name} must be true or false, got {v!r}")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(schema), values)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        raise ValueError(f"{group}.{key}: {str(e).splitlines()[0]} (allowed keys: {sorted(init)})") from None
    return {k: v for k, v in OmegaConf.to_container(merged, resolve=True).items() if k in init}


def int_setting(cfg: Mapping[str, Any], key: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """A recipe's own top-level ``cfg[key]`` as an int in [``minimum``, ``maximum``]. A whole float
    (``2e3``) counts; ``1.5``, a bool or a string raise a ValueError naming ``key`` and what is allowed."""
    v = cfg[key]
    allowed = "an integer" + (f" >= {minimum}" if minimum is not None else "")
    if isinstance(v, bool) or not (isinstance(v, int) or (isinstance(v, float) and v.is_integer())):
        raise ValueError(f"{key} must be {allowed}, got {v!r}")
    if minimum is not None and v < minimum:
        raise ValueError(f"{key} must be {allowed}, got {v!r}")
    if maximum is not None and v > maximum:
        raise ValueError(f"{key} must be <= {maximum}, got {v!r}")
    return int(v)


def bool_setting(cfg: Mapping[str, Any], key: str, default: bool | None = None) -> bool:
    """A recipe's own top-level ``cfg[key]`` (``default`` when absent) as a bool; anything but true
    or false raises a ValueError naming ``key`` (``bool("no")`` is True: ``force=no`` would force)."""
    v = cfg.get(key, default)
    if not isinstance(v, bool):
        raise ValueError(f"{key} must be true or false, got {v!r}")
    return v


def names_setting(cfg: Mapping[str, Any], key: str, default: Sequence[str] = ()) -> list[str]:
    """A recipe's own top-level ``cfg[key]`` as a list of names: one name (``stages=fig4``) or a
    list (``stages=[fig4,table2]``); empty or absent gives ``default``. Else a ValueError naming ``key``."""
    v = cfg.get(key)
    if v is None:
        return list(default)
    if isinstance(v, str):
        return [v]
    if isinstance(v, Sequence):  # list, tuple, OmegaConf ListConfig
        names = list(v)
        if all(isinstance(n, str) for n in names):
            return names or list(default)
    raise ValueError(f"{key} must be a name or a list of names, e.g. {key}=[a,b], got {v!r}")


def float_setting(cfg: Mapping[str, Any], key: str, above: float | None = None) -> float:
    """A recipe's own top-level ``cfg[key]`` as a finite float, greater than ``above`` when given;
    else a ValueError naming ``key``."""
    v = cfg[key]
    allowed = "a finite number" + (f" > {above}" if above is not None else "")
    if not is_real(v) or (above is not None and not v > above):
        raise ValueError(f"{key} must be {allowed}, got {v!r}")
    return float(v)


def sea_state_from_cfg(cfg: Mapping[str, Any]) -> SeaState:
    """A validated :class:`SeaState` from the ``sea_state`` group."""
    d = check_against(SeaState, cfg, "sea_state")
    try:
        return SeaState(**d)
    except ValueError as e:
        msg = str(e)
        raise ValueError(msg if msg.startswith("sea_state") else f"sea_state: {msg}") from None


def controller_from_cfg(cfg: Mapping[str, Any], dt: float | None = None,
                        dt_setting: str = "env.physics_dt_s") -> dict:
    """A validated controller mapping (``name`` + gains) from the ``controller`` group.

    ``dt`` (the physics step, the setting ``dt_setting``) is the controller's step when given: a
    ``controller.dt`` must equal it (:func:`~oceandiv.control.autopilot.with_physics_dt`). The result
    is what :func:`oceandiv.control.autopilot.build_controller` takes."""
    d = to_dict(cfg)
    name = d.pop("name", None)
    if name not in CONTROLLERS:
        raise ValueError(f"controller.name must be one of {sorted(CONTROLLERS)}, got {name!r}")
    if dt is not None:
        d = with_physics_dt(d, dt, dt_setting)
    d = check_against(CONTROLLERS[name][1], d, "controller")
    CONTROLLERS[name][1](**d)  # value checks (ranges) with the key named
    return {"name": name, **d}


def resolve_device(name: str | torch.device | None) -> torch.device:
    """``auto`` -> CUDA when available else CPU; ``cpu`` / ``cuda`` / ``cuda:N`` as given."""
    if isinstance(name, torch.device):
        return name
    name = "auto" if name is None else str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu" or re.fullmatch(r"cuda(:\d+)?", name):
        if name.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"device={name!r} requested but CUDA is not available; allowed here: auto, cpu")
        dev = torch.device(name)
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device={name!r}: this machine has {torch.cuda.device_count()} CUDA device(s); allowed: "
                             f"auto, cpu, cuda, cuda:0 .. cuda:{torch.cuda.device_count() - 1}")
        return dev
    raise ValueError(f"device must be one of auto, cpu, cuda[:N], got {name!r}")


def set_threads(n: int | None) -> None:
    """Set torch's intra-op threads (``threads`` in the configs; None or 0 keeps torch's default).

    One thread is the default: these workloads are many small tensor ops, most below ATen's
    parallel grain size, so a second thread does not speed a gradient update up (BENCHMARKS.md)
    and only competes with other processes (a collector worker, a second run) for the cores."""
    if n is None:
        return
    n = int_setting({"threads": n}, "threads", minimum=0)  # 0 keeps torch's default
    if n:
        torch.set_num_threads(n)


#: A run's evaluation envs are seeded ``seed + EVAL_SEED_OFFSET`` (recipes/train.py).
EVAL_SEED_OFFSET = 10_000


def seed_setting(cfg: Mapping[str, Any], key: str = "seed", headroom: int = 0) -> int:
    """``cfg[key]`` as a seed: an integer in [0, 2**63 - 1 - ``headroom``] (int64 streams; the headroom
    for the seeds derived from it by an offset); else a ValueError naming ``key``."""
    return int_setting(cfg, key, minimum=0, maximum=SEED_RANGE[1] - headroom)


def run_seed(cfg: Mapping[str, Any]) -> int:
    """The run's top-level ``seed`` (default 0) as an int >= 0; a fraction, bool or string raises a
    ValueError naming ``seed`` (``int()`` would turn ``seed=1.5`` into seed 1 without a word). Its
    evaluation seed ``seed + EVAL_SEED_OFFSET`` must fit int64 too."""
    return seed_setting({"seed": cfg.get("seed", 0)}, headroom=EVAL_SEED_OFFSET)


def path_setting(cfg: Mapping[str, Any], key: str) -> Path:
    """A recipe's output path ``cfg[key]`` (a non-empty string); else a ValueError naming ``key``,
    before the work whose results it would hold (``Path(None)`` failed after it, naming nothing)."""
    v = cfg[key]
    if not (isinstance(v, (str, Path)) and str(v).strip()):
        raise ValueError(f"{key} must be a path (a non-empty string), got {v!r}")
    return Path(v)


def asks_for_multirun(argv: Sequence[str]) -> bool:
    """Whether a recipe's command line ``argv`` asks Hydra for a sweep: ``-m``, ``--multirun`` or any
    unambiguous prefix of it (Hydra's parser takes ``--m``, ``--mu``, ...), or ``hydra.mode=MULTIRUN``."""
    return any(a == "-m" or len(a) >= 3 and "--multirun".startswith(a)
               or a.replace(" ", "").lower().lstrip("+") == "hydra.mode=multirun" for a in argv)


def refuse_multirun(argv: Sequence[str], recipe: str, why: str) -> None:
    """``SystemExit`` when ``argv`` asks Hydra for a sweep (:func:`asks_for_multirun`) of a recipe that
    runs one job: ``why`` says what its jobs would share (one output path, overwritten job by job)."""
    if asks_for_multirun(argv):
        raise SystemExit(f"{recipe} runs one job, not a sweep (-m): {why}. Run it once per setting, each with "
                         "its own output path")


_SWEEP_FUNCTIONS = ("range(", "choice(", "interval(", "glob(", "tag(")


def _sweep_values(value: str) -> int:
    """How many values a Hydra override value sweeps: commas outside brackets and quotes separate them
    (``a,b`` is 2, ``[a,b]`` is 1); a sweep function (``range(...)``, ``choice(...)``) counts as many."""
    if value.strip().startswith(_SWEEP_FUNCTIONS):
        return 2
    depth, quote, n = 0, None, 1
    for ch in value:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            n += 1
    return n


def refuse_a_sweep_of_one_resume(argv: Sequence[str]) -> None:
    """``SystemExit`` for a ``train.py`` sweep in which several jobs would continue one run
    (``-m resume=<ckpt> train.episodes=400,600``, or ``resume=a.pt,b.pt`` with another swept key):
    each would extend and overwrite the same run directory. One job per checkpoint is fine
    (``-m resume=a.pt,b.pt``, or ``-m`` with one ``resume`` to reach a launcher)."""
    if not asks_for_multirun(argv):
        return
    overrides = [a.lstrip("+").partition("=") for a in argv if "=" in a and not a.startswith("-")]
    resume = [v for k, _, v in overrides if k == "resume" and v not in ("", "null")]
    swept = [k for k, _, v in overrides if k != "resume" and not k.startswith("hydra") and _sweep_values(v) > 1]
    if resume and swept:
        raise SystemExit(f"train.py -m resume={resume[0]} with {swept[0]} swept: several jobs would continue, and "
                         "overwrite, one run; continue each run once per setting (or sweep over checkpoints alone)")


def time_hidden_of(diffusion_cfg: Mapping[str, Any]) -> int:
    """The U-Net's time-MLP width of an ``agent.diffusion`` config; configs written before the
    ``time_hidden`` key existed (or with it null, which the settings take as missing) trained
    Diffusion Policy's ``4 x embed_dim``."""
    width = diffusion_cfg.get("time_hidden")
    return 4 * int(diffusion_cfg.get("embed_dim", 256)) if width is None else int(width)


def compose_config(overrides: Sequence[str] = (), config_name: str = "config") -> dict:
    """Compose ``conf/<config_name>.yaml`` with Hydra overrides into a plain, resolved dict.

    Works inside a running Hydra app (it reuses the app's config search path, which is ``conf/``
    for every recipe) and outside one. ``run_dir`` (a ``${hydra:...}`` interpolation) is dropped."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    ov = list(overrides)
    if config_name == "config" and not any(o.startswith("run_dir=") for o in ov):
        ov.append("run_dir=null")
    if GlobalHydra.instance().is_initialized():
        cfg = compose(config_name=config_name, overrides=ov)
    else:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose(config_name=config_name, overrides=ov)
    out = OmegaConf.to_container(cfg, resolve=True)
    out.pop("run_dir", None)
    out.pop("hydra", None)
    return out
