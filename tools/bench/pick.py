"""``posegrasp bench pick``: randomized picks through the real processes, closed loop vs open loop.

The trials are spread evenly over the object models (:func:`trial_object`: by default every model
on the object search path, with ``--objects-dir DIR`` only those in DIR, with ``--objects`` those
named). Each trial draws (seeded by ``--seed`` and the trial index) the object's pose on the
table (x, y jitter around the default spot in the robot base frame b, yaw about z_b; its resting
face is drawn by the simulator unless ``--upright``), a depth noise level (the axial sigma terms
of every camera scaled by U(0.5, 2)) and a calibration error of every fixed camera (the error the
simulator right-multiplies onto the published T_bc, in the camera frame: N(0, 2 mm) per axis and
N(0, 0.2 deg) per roll/pitch/yaw). The same trial is run in every mode (paired comparison), the
mode order alternating trial by trial so slow drifts of the machine load hit both modes alike.
One run = ``python -m tools.cli up --config <trial TOML> --quiet`` (:mod:`tools.bench.pick_run`).
Statistics per object and in total: :mod:`tools.bench.pick_stats`; table and plot:
:mod:`tools.bench.pick_report`.

Modes are TOML overrides of the ``[executor]`` table: ``closed_loop`` keeps the executor's
defaults, ``open_loop`` applies :data:`OPEN_LOOP_OVERRIDES`. Units: m, rad, s (wall unless
a name says sim).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import sys
import tempfile
import typing
from pathlib import Path

import numpy as np

from runtime.config import ConfigError, dumps_toml, from_dict, to_dict
from tools.bench.pick_report import bar, print_table, write_png
from tools.bench.pick_run import parse_summary, run_interruptible, run_trial, stop_run
from tools.bench.pick_stats import aggregate, aggregate_per_object

__all__ = [
    "MODES",
    "OPEN_LOOP_OVERRIDES",
    "PlacementError",
    "TrialSpace",
    "check_overrides",
    "parse_summary",
    "resume_records",
    "run_bench_pick",
    "run_trial",
    "select_objects",
    "stop_run",
    "trial_config",
    "trial_object",
    "trial_params",
    "validate_config",
]

# The open-loop baseline: a single-shot estimate (the first one fused), no correction during
# the approach, no retry. Nested tables are nested dicts ({"advanced": {"approach": {...}}} =
# [executor.advanced.approach]); the bench checks every key against ExecutorConfig before the
# first run.
OPEN_LOOP_OVERRIDES: dict = {
    "max_attempts": 1,
    "min_estimate_observations": 1,
    "advanced": {"approach": {"closed_loop": False}},
}

#: mode name -> overrides of the [executor] table
MODES: dict[str, dict] = {"closed_loop": {}, "open_loop": OPEN_LOOP_OVERRIDES}


@dataclasses.dataclass(frozen=True)
class TrialSpace:
    """Ranges the trial parameters are drawn from (m, rad; base frame b); ``objects``: the object
    models the trials are spread over (:func:`trial_object`)."""

    objects: tuple[str, ...] = ("box_a",)
    center_xy_m: tuple[float, float] = (0.5, 0.0)  # the default spot: in reach and in view
    xy_jitter_m: float = 0.08  # x, y ~ centre + U(+-jitter)
    yaw_range_rad: float = math.pi  # yaw ~ U(+-range)
    noise_scale_range: tuple[float, float] = (0.5, 2.0)  # axial sigma factor ~ U(lo, hi)
    calib_sigma_t_m: float = 0.002  # per axis, camera frame (the sim's published extrinsic sigma)
    calib_sigma_r_rad: float = 0.002  # per roll/pitch/yaw
    random_face: bool = True  # let the sim draw a stable resting face (seeded by sim_seed)
    real_time_factor: float = 1.0  # [sim] real_time_factor of every run (sim s per wall s)

    def __post_init__(self) -> None:
        lo, hi = self.noise_scale_range
        for ok, why in [
            (bool(self.objects), "--objects needs at least one object model"),
            (len(set(self.objects)) == len(self.objects), f"objects named twice: {list(self.objects)}"),
            (self.xy_jitter_m >= 0.0, "xy jitter must be >= 0"),
            (0.0 <= self.yaw_range_rad <= math.pi, "yaw range must be in [0, pi]"),
            (0.0 < lo <= hi, "noise scale range needs 0 < lo <= hi"),
            (self.calib_sigma_t_m >= 0.0 and self.calib_sigma_r_rad >= 0.0, "calibration sigmas >= 0"),
            (self.real_time_factor > 0.0, "real-time factor must be > 0"),
        ]:
            if not ok:
                raise ConfigError(f"bench pick: {why}")


def trial_object(index: int, seed: int, objects: typing.Sequence[str]) -> str:
    """The object of trial ``index``: the trials go round the K objects in blocks of K, each block
    in its own seeded order, so the first N trials (any N) hold every object floor(N/K) or
    ceil(N/K) times, and which get the extra ones is seeded. Independent of the number of trials."""
    if not objects:
        raise ConfigError("bench pick: no object models to spread the trials over")
    block, pos = divmod(int(index), len(objects))
    order = np.random.default_rng([int(seed), block, len(objects)]).permutation(len(objects))
    return str(objects[int(order[pos])])


def trial_params(index: int, seed: int, space: TrialSpace, world_cameras: typing.Sequence[str]) -> dict:
    """The randomized parameters of trial ``index`` (independent of the number of trials): its
    object (:func:`trial_object`), pose, noise level and calibration errors.

    ``world_cameras``: ids of the fixed cameras that get a calibration error.
    """
    rng = np.random.default_rng([int(seed), int(index)])
    cx, cy = space.center_xy_m
    j = space.xy_jitter_m
    return {
        "trial": int(index),
        "object_id": trial_object(index, seed, space.objects),
        "xy_m": [round(float(cx + rng.uniform(-j, j)), 5), round(float(cy + rng.uniform(-j, j)), 5)],
        "yaw_rad": round(float(rng.uniform(-space.yaw_range_rad, space.yaw_range_rad)), 5),
        "random_face": space.random_face,
        "real_time_factor": space.real_time_factor,
        "sim_seed": int(rng.integers(0, 2**31 - 1)),
        "noise_scale": round(float(rng.uniform(*space.noise_scale_range)), 4),
        "calib_error": {
            cid: {
                "xyz_m": [round(float(v), 6) for v in rng.normal(0.0, space.calib_sigma_t_m, 3)],
                "rpy_rad": [round(float(v), 7) for v in rng.normal(0.0, space.calib_sigma_r_rad, 3)],
            }
            for cid in world_cameras
        },
    }


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def trial_config(params: dict, executor_overrides: dict, base: dict | None = None) -> dict:
    """TOML data of one run: ``base`` (a scenario's tables) with the trial and the mode applied.

    The target (the base's first object, or the default one) is replaced by the trial's object
    at a fixed pose; other objects of the base stay (they avoid the target), except instances of
    the trial object's model; the executor picks the target alone (``task = ""``). ``[scenario]
    objects_dirs`` is the base's. Every camera keeps
    its base settings with the axial noise scaled; fixed cameras get the drawn calibration error.
    """
    from messages.scenario import ObjectSpawn, ScenarioConfig

    base = dict(base or {})
    scenario_base = from_dict(ScenarioConfig, base.get("scenario", {}), "scenario")
    target = ObjectSpawn(
        object_id=params["object_id"],
        xyz_m=(params["xy_m"][0], params["xy_m"][1], 0.0),
        rpy_rad=(0.0, 0.0, params["yaw_rad"]),
        random_face=bool(params["random_face"]),
        rest_on_table=True,
    )
    cams = []
    for c in scenario_base.cameras:
        s = params["noise_scale"]
        noise = dataclasses.replace(
            c.noise, axial_sigma0_m=c.noise.axial_sigma0_m * s, axial_k_per_m2=c.noise.axial_k_per_m2 * s
        )
        err = params["calib_error"].get(c.camera_id) if c.mount == "world" else None
        if err is not None:
            c = dataclasses.replace(
                c, calib_error_xyz_m=tuple(err["xyz_m"]), calib_error_rpy_rad=tuple(err["rpy_rad"])
            )
        cams.append(to_dict(dataclasses.replace(c, noise=noise)))
    # the front end tells objects apart by model: another instance of the target's model goes
    others = [to_dict(o) for o in scenario_base.objects[1:] if o.object_id != params["object_id"]]
    scenario = {
        **base.get("scenario", {}),
        "seed": params["sim_seed"],
        "objects": [to_dict(target), *others],
        "cameras": cams,
        "target_object_id": params["object_id"],
    }
    out = {**base, "scenario": scenario}
    if "real_time_factor" in params:
        out["sim"] = {**base.get("sim", {}), "real_time_factor": params["real_time_factor"]}
    # one pick of the trial's object (a base that clears its table, clutter5, picks the target only)
    out["executor"] = {**_merge(base.get("executor", {}), executor_overrides), "task": ""}
    return out


def check_overrides(overrides: dict, cls: type | None = None, where: str = "executor") -> None:
    """Raise ConfigError naming every override key the executor's config does not know."""
    if cls is None:
        from grasp_executor.config import ExecutorConfig

        cls = ExecutorConfig
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for k, v in overrides.items():
        if k not in names:
            raise ConfigError(
                f"open-loop baseline: [{where}] has no key {k!r} (OPEN_LOOP_OVERRIDES in "
                f"tools/bench/pick.py names it, {cls.__name__} does not); known: {sorted(names)}"
            )
        if isinstance(v, dict):
            if not dataclasses.is_dataclass(hints[k]):
                raise ConfigError(f"open-loop baseline: [{where}] {k!r} is not a table")
            check_overrides(v, hints[k], f"{where}.{k}")


def validate_config(path: Path) -> dict:
    """Load every table of a generated TOML with the project's loader; place the objects (models
    from the file's ``[scenario] objects_dirs``, then the usual search path).

    Returns ``{"sim": SimConfig, "executor": ExecutorConfig, ...}`` (every node); raises ConfigError.
    """
    from messages.objects import object_search_path
    from robot_sim.scenario import place_objects
    from runtime.cli_args import objects_dirs
    from tools.nodes import load_all

    out = load_all(path)
    dirs = objects_dirs((), out["sim"].scenario.objects_dirs, path)
    try:
        place_objects(out["sim"], object_search_path(dirs))
    except ValueError as e:
        raise PlacementError(f"{path.name}: {e}") from None
    return out


class PlacementError(ConfigError):
    """A trial's objects cannot be placed (its drawn pose, or an object too large for the
    spawn region): that trial fails as "error: cannot place the objects", the others run."""


# ------------------------------------------------------------------ main
def _base(args) -> tuple[dict, str, Path | None]:
    """The base scenario's tables, its name for the report and its file (None: built-in)."""
    if not getattr(args, "scenario", None):
        return {}, "built-in defaults", None
    from runtime.config import read_toml, scenario_path

    try:
        p = scenario_path(args.scenario)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    return read_toml(p), str(p), p


def select_objects(
    names: typing.Sequence[str] | None, cli_dirs: typing.Sequence[Path], dirs: typing.Sequence[Path]
) -> tuple[str, ...]:
    """The object models a bench spreads its trials over: ``names`` (``--objects``, from the
    search path with ``dirs`` in front) if given, else every model in ``cli_dirs``
    (``--objects-dir``: a held-out set) if any, else every model on the search path. Sorted by id
    unless named; ConfigError for an unknown id or an empty selection."""
    from messages.objects import list_object_models, object_search_path
    from runtime.cli_args import check_object_ids

    if names:
        ids = tuple(dict.fromkeys(names))
    else:
        where = list(cli_dirs) if cli_dirs else object_search_path(dirs)
        ids = tuple(list_object_models(where))
        if not ids:
            raise ConfigError(f"bench pick: no object models (<id>.toml) in {', '.join(map(str, where))}")
    check_object_ids(ids, dirs, where="--objects" if names else "bench pick")
    return ids


def _space(args, scenario, objects: tuple[str, ...]) -> TrialSpace:
    world = [c for c in scenario.cameras if c.mount == "world"]
    published = {(c.extrinsic_sigma_t_m, c.extrinsic_sigma_r_rad) for c in world}
    if len(published) > 1 and (args.calib_sigma_mm is None or args.calib_sigma_deg is None):
        raise ConfigError(
            "bench pick: the fixed cameras publish different extrinsic sigmas; give --calib-sigma-mm "
            "and --calib-sigma-deg"
        )
    pub_t, pub_r = published.pop() if published else (0.0, 0.0)
    return TrialSpace(
        objects=objects,
        xy_jitter_m=args.xy_jitter_m,
        yaw_range_rad=args.yaw_range_rad,
        calib_sigma_t_m=pub_t if args.calib_sigma_mm is None else 1e-3 * args.calib_sigma_mm,
        calib_sigma_r_rad=pub_r if args.calib_sigma_deg is None else math.radians(args.calib_sigma_deg),
        random_face=getattr(args, "random_face", True),
        real_time_factor=getattr(args, "real_time_factor", 1.0),
    )


def _fixed_camera_pose(cams) -> np.ndarray | None:
    """The true T_bc of the fixed camera when there is exactly one (else None)."""
    from messages.camera_model import T_bc_from_look_at

    world = [c for c in cams if c.mount == "world"]
    return T_bc_from_look_at(world[0].eye_m, world[0].target_m, world[0].up) if len(world) == 1 else None


def _setup(args) -> dict:
    """Check the arguments and the mode overrides; the settings recorded in the JSON.

    The base's ``[scenario] objects_dirs`` becomes ``--objects-dir`` then the base's entries, all
    absolute (every run's TOML lives in a temporary directory)."""
    from messages.scenario import ScenarioConfig
    from runtime.cli_args import objects_dirs

    n = args.trials if args.trials is not None else (2 if args.quick else 200)
    modes = list(args.modes or MODES)
    if n < 1 or any(m not in MODES for m in modes) or args.timeout_s <= 0:
        raise ConfigError(f"bench pick: need --trials >= 1, --timeout-s > 0, modes in {list(MODES)}")
    for flag, what in (("keep_configs", "the TOMLs"), ("keep_failed", "the failed runs")):
        if getattr(args, flag, False) and not args.json:
            raise ConfigError(
                f"bench pick: --{flag.replace('_', '-')} keeps {what} beside the --json file; give --json"
            )
    for m in modes:
        check_overrides(MODES[m])
    base, base_name, base_path = _base(args)
    scenario = from_dict(ScenarioConfig, base.get("scenario", {}), "scenario")
    cli_dirs = objects_dirs(getattr(args, "objects_dir", None) or (), (), None)
    dirs = objects_dirs(cli_dirs, scenario.objects_dirs, base_path)
    if dirs:
        base = {**base, "scenario": {**base.get("scenario", {}), "objects_dirs": [str(d) for d in dirs]}}
    space = _space(args, scenario, select_objects(args.objects, cli_dirs, dirs))
    world = [c.camera_id for c in scenario.cameras if c.mount == "world"]
    return {
        "trials": n,
        "modes": modes,
        "mode_overrides": {m: MODES[m] for m in modes},
        "seed": args.seed,
        "timeout_s": args.timeout_s,
        "base": base_name,
        "base_tables": base,
        "objects_dirs": [str(d) for d in dirs],
        "space": space,
        "world_cameras_with_calib_error": world,
        "T_bc_true": _fixed_camera_pose(scenario.cameras),
        "keep_failed_dir": (
            str(Path(args.json).with_name(Path(args.json).stem + "_failed"))
            if getattr(args, "keep_failed", False)
            else None
        ),
    }


def _run_trials(st: dict, cfg_dir: Path, records: list[dict], on_pair) -> None:
    """Every trial in every mode (order alternating per trial), appending to ``records``; a
    progress line on stderr before each run. Trials already in ``records`` (a resumed bench:
    :func:`resume_records`) are not run again."""
    modes, n = st["modes"], st["trials"]
    ok = {
        m: sum(r["mode"] == m and r["summary"].get("result") == "succeeded" for r in records) for m in modes
    }
    done = {r["trial"] for r in records}
    for i in range(n):
        if i in done:
            continue
        params = trial_params(i, st["seed"], st["space"], st["world_cameras_with_calib_error"])
        for m in modes if i % 2 == 0 else modes[::-1]:
            path = cfg_dir / f"trial_{i:04d}_{m}.toml"
            path.write_text(dumps_toml(trial_config(params, MODES[m], st["base_tables"])))
            sys.stderr.write(bar(len(records), n * len(modes), f"{m} {params['object_id']}", ok))
            sys.stderr.flush()
            try:
                validate_config(path)  # every table loads and the objects can be placed
                r = run_trial(path, st["timeout_s"])
            except PlacementError as e:
                reason = f"cannot place the objects: {e}"
                r = {
                    "summary": {"result": "error", "reason": reason, "attempts": 0},
                    "exit_code": None,
                    "wall_s": 0.0,
                }
            ok[m] += r["summary"].get("result") == "succeeded"
            if st.get("keep_failed_dir") and r["summary"].get("result") != "succeeded":
                keep = Path(st["keep_failed_dir"])
                keep.mkdir(parents=True, exist_ok=True)
                for src in (path, path.with_suffix(".run")):
                    if src.exists():
                        shutil.copytree(src, keep / src.name) if src.is_dir() else shutil.copy2(
                            src, keep / src.name
                        )
            records.append({"trial": i, "mode": m, "params": params, **r})
        on_pair()
    sys.stderr.write(bar(len(records), n * len(modes), "done", ok) + "\n")


# Settings that may differ between an interrupted bench and its resumption (where the failed runs
# are kept is a path, not a condition of the trials).
_RESUME_FREE = ("keep_failed_dir",)


def resume_records(previous: dict, settings: dict, machine: dict) -> list[dict]:
    """The records of an interrupted ``bench pick`` JSON that a resumed run keeps: every trial
    run in all of its modes (a trial cut off between its modes is run again, whole). Refused
    (ConfigError, naming what differs) when the JSON is another bench, its settings are not
    these (seed, trials, modes, objects, scenario, noise, ...), or it ran on another commit or
    on a modified tree: a figure is one commit's."""
    if previous.get("bench") != "pick" or not isinstance(previous.get("trials"), list):
        raise ConfigError("bench pick --resume: the --json file is not a bench pick result")
    old = previous.get("settings", {})
    differ = sorted(
        k
        for k in set(old) | set(settings)
        if k not in _RESUME_FREE
        and json.dumps(old.get(k), sort_keys=True) != json.dumps(settings.get(k), sort_keys=True)
    )
    if differ:
        raise ConfigError(f"bench pick --resume: the settings differ from the recorded run in {differ}")
    was = previous.get("machine", {})
    same = was.get("commit") is not None and was.get("commit") == machine.get("commit")
    if not same or was.get("tree_dirty") is not False or machine.get("tree_dirty") is not False:
        raise ConfigError(
            f"bench pick --resume: the recorded run is at commit {was.get('commit')} (modified tree: "
            f"{was.get('tree_dirty')}), this checkout at {machine.get('commit')} (modified tree: "
            f"{machine.get('tree_dirty')}); resume only on the same unmodified commit"
        )
    modes = settings["modes"]
    by_trial: dict[int, list[dict]] = {}
    for r in previous["trials"]:
        by_trial.setdefault(int(r["trial"]), []).append(r)
    keep = [i for i, rs in sorted(by_trial.items()) if sorted(r["mode"] for r in rs) == sorted(modes)]
    return [r for i in keep for r in by_trial[i]]


def run_bench_pick(args) -> int:
    from tools.bench.machine import machine_info

    st = _setup(args)
    modes, space = st["modes"], st["space"]
    machine = machine_info()
    settings = {k: to_dict(v) for k, v in st.items() if k not in ("base_tables", "T_bc_true")}
    settings = json.loads(json.dumps(settings))  # as the JSON holds them (tuples are lists)
    records: list[dict] = []
    if getattr(args, "resume", False):
        if not args.json:
            raise ConfigError("bench pick: --resume continues the --json file; give --json")
        path = Path(args.json)
        if path.exists():
            try:
                previous = json.loads(path.read_text())
            except (OSError, ValueError) as e:
                raise ConfigError(f"bench pick --resume: cannot read {path}: {e}") from e
            records = resume_records(previous, settings, machine)
    per = -(-st["trials"] // len(space.objects))
    print(f"posegrasp bench pick — {machine['cpus']} cpus, {machine['cpu']}")
    print(
        f"{st['trials']} trials x {len(modes)} modes ({', '.join(modes)}), seed {args.seed}, base "
        f"{st['base']}; {len(space.objects)} objects {list(space.objects)} (up to {per} trials each), "
        f"{'random resting face' if space.random_face else 'upright'}, xy +-{space.xy_jitter_m} m, yaw "
        f"+-{space.yaw_range_rad:.2f} rad, axial noise x U{space.noise_scale_range}, calibration "
        f"{1e3 * space.calib_sigma_t_m:g} mm / {1e3 * space.calib_sigma_r_rad:g} mrad std, real-time "
        f"factor {space.real_time_factor:g}; `up --timeout-s {args.timeout_s:g}`"
    )
    if st["objects_dirs"]:
        print(f"objects searched first in {', '.join(st['objects_dirs'])}")
    if records:
        print(f"resumed {args.json}: {len({r['trial'] for r in records})} of {st['trials']} trials kept")
    sys.stdout.flush()
    out: dict = {"bench": "pick", "machine": machine, "settings": settings, "complete": False}

    def dump() -> None:
        out.update(
            trials=records,
            aggregates=aggregate(records, modes, st["T_bc_true"]),
            per_object=aggregate_per_object(records, modes, space.objects, st["T_bc_true"]),
        )
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=1) + "\n")

    tmp = tempfile.TemporaryDirectory(prefix="posegrasp-bench-pick-")
    cfg_dir = Path(tmp.name)
    if args.keep_configs:
        cfg_dir = Path(args.json).with_name(Path(args.json).stem + "_configs")
        cfg_dir.mkdir(parents=True, exist_ok=True)
    try:
        out["complete"] = run_interruptible(lambda: _run_trials(st, cfg_dir, records, dump), "trial")
    finally:
        tmp.cleanup()
    dump()
    print_table(out["aggregates"], modes, out["per_object"])
    if args.json:
        print(f"wrote {args.json}" + (f" (configs in {cfg_dir})" if args.keep_configs else ""))
    if args.png:
        write_png(args.png, out["aggregates"], modes, out["per_object"])
        print(f"wrote {args.png}")
    return 0 if out["complete"] else 130
