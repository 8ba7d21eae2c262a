"""The ``cosurg`` command line: the one place that names every layer.

A :class:`~cosurg.errors.CosurgError` is printed as one line on stderr and the
command exits with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cosurg import __version__
from cosurg.errors import ConfigError, CosurgError


def _progress(desc: str, total: int) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, unit="it", leave=False, mininterval=0.2)


def _write_config(out: Path, command: str, config: dict[str, Any]) -> None:
    """Write the resolved configuration and seed next to the outputs."""
    record = {
        "cosurg_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "command": command,
        "argv": sys.argv[1:],
        "created_unix_s": time.time(),
        **config,
    }
    (out / "config.json").write_text(json.dumps(record, indent=2, default=str) + "\n")


# --------------------------------------------------------------------------- learn
def cmd_learn(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from cosurg.demos import Demonstration, load_demo
    from cosurg.lfd import ALGOS, GridMDP, IRLConfig, learn, learn_joint
    from cosurg.lfd.evaluate import reproduction_error
    from cosurg.lfd.figures import plot_learning_curves
    from cosurg.planning import plan_path
    from cosurg.workspace import Grid

    if args.seed < 0:  # checked before any progress bar is drawn
        raise ConfigError(f"--seed: {args.seed}; expected an integer >= 0")
    algos = ALGOS if args.algo == "both" else (args.algo,)
    cfg = IRLConfig(estimator=args.estimator)
    if args.iterations is not None:
        cfg = replace(cfg, iterations=args.iterations)
    if args.episodes is not None:
        cfg = replace(cfg, episodes=args.episodes)
    grid = Grid(shape=(args.grid, args.grid, args.grid))
    mdp = GridMDP(grid, args.connectivity)  # checks the memory estimate before allocating
    demos = [load_demo(d) for d in args.demo]
    if args.joint and len(demos) < 2:
        raise ConfigError("--joint: needs two or more --demo")
    groups = [demos] if args.joint else [[d] for d in demos]
    out_root = Path(args.out)
    lines = []
    for group in groups:
        label = " + ".join(d.name for d in group)
        name0 = group[0].name
        one = (
            name0.replace("bundled:", "trial_")
            if name0.startswith("bundled:")
            else Path(name0).stem
        )
        out = out_root if len(groups) == 1 else out_root / one
        out.mkdir(parents=True, exist_ok=True)
        summary: dict[str, dict[str, Any]] = {}
        histories = {}
        for algo in algos:
            n = cfg.iterations if cfg.estimator == "exact" else cfg.episodes
            with _progress(f"{label} {algo} ({cfg.estimator})", n) as bar:
                kw: dict[str, Any] = dict(
                    seed=args.seed, mdp=mdp, progress=lambda _i, _n: bar.update(1)
                )
                if args.joint:
                    names = [d.name for d in group]
                    done = learn_joint([d.positions for d in group], algo, cfg, names=names, **kw)
                else:
                    done = learn(group[0].positions, algo, cfg, **kw)
            res = done.result
            d = done.policy.save(out / algo, res.history)
            per = []
            for k, (demo, s_k) in enumerate(zip(group, done.per_demo, strict=True)):
                pos = done.demos_mm[k]
                plan = plan_path(done.policy, pos[0], pos[-1])
                if len(plan.smooth_mm) > 1:
                    s_k = s_k.with_reproduction(*reproduction_error(plan.smooth_mm, pos))
                per.append(s_k)
                centres = grid.centre_of(plan.states)
                # Evenly spaced times over the demonstration's duration, so the file
                # is itself a valid demonstration.
                t = np.linspace(0.0, demo.duration_s, len(centres))
                suffix = f"_{k + 1}" if len(group) > 1 else ""
                Demonstration(t, centres).save(d / f"learned_path{suffix}.csv")
                if not s_k.ok:
                    print(
                        f"cosurg: warning: {demo.name} {algo}: learning failed: "
                        f"{'; '.join(s_k.problems())} (see {out / 'summary.json'})",
                        file=sys.stderr,
                    )
            worst = min(per, key=lambda s: (s.ok, s.demo_match))
            entry = worst.to_dict()
            if len(group) > 1:
                entry["per_demo"] = {dm.name: s.to_dict() for dm, s in zip(group, per, strict=True)}
            summary[algo] = entry
            histories[algo] = res.history
            repro = (
                f"repro={worst.repro_mean_mm:.2f}/{worst.repro_max_mm:.2f}mm "
                if worst.repro_mean_mm is not None and worst.repro_max_mm is not None
                else ""
            )
            lines.append(
                f"{label:>10} {algo:>6}: ok={worst.ok!s:5} reached={worst.reached_target!s:5} "
                f"demo_match={worst.demo_match:.2f} {repro}"
                f"success_rate={worst.success_rate:.3f} "
                f"convergence={worst.convergence_episode} wall={worst.wall_s:.2f}s"
            )
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        if len(algos) == 2:
            fig = plot_learning_curves(histories, title=label)
            fig.savefig(out / "learning_curves.png", dpi=120)
        _write_config(
            out,
            "learn",
            {
                "seed": args.seed,
                "demo": label,
                "demos": [d.name for d in group],
                "joint": bool(args.joint),
                "algos": list(algos),
                "grid_shape": list(grid.shape),
                "workspace_lo_mm": list(grid.workspace.lo),
                "workspace_hi_mm": list(grid.workspace.hi),
                "connectivity": args.connectivity,
                "irl": cfg.to_dict(),
            },
        )
    print("\n".join(lines))
    print(f"outputs: {out_root.resolve()}")
    return 0


# --------------------------------------------------------------------------- plan
def _xyz(text: str | None, name: str) -> np.ndarray | None:
    if text is None:
        return None
    try:
        v = np.array([float(c) for c in text.split(",")])
    except ValueError:
        v = np.array([])
    if v.shape != (3,):
        raise ConfigError(f"{name}: {text!r}; expected three numbers x,y,z in mm")
    return v


def cmd_plan(args: argparse.Namespace) -> int:
    from cosurg.demos import Demonstration
    from cosurg.lfd import LearnedPolicy
    from cosurg.planning import PotentialField, compare_smoothing, plan_path, plot_planned_path

    start, target = _xyz(args.start, "--start"), _xyz(args.target, "--target")
    policy = LearnedPolicy.load(args.policy)
    plan = plan_path(policy, start, target, spacing_mm=args.spacing)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    smooth = plan.smooth_mm
    # t: arc length over a nominal 20 mm/s, so the file is itself a valid demonstration
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(smooth, axis=0), axis=1))]
    t = s / 20.0 if len(s) > 1 and s[-1] > 0 else np.arange(len(s), dtype=float)
    Demonstration(t, smooth).save(out / "planned_path.csv")
    if len(smooth) > 1:
        plot_planned_path(
            plan.raw_mm, smooth, PotentialField(smooth), out_path=out / "planned_path.png"
        )
    cmp = compare_smoothing(plan.raw_mm, args.spacing) if len(plan.raw_mm) > 2 else None
    _write_config(
        out,
        "plan",
        {
            "policy": str(Path(args.policy).resolve()),
            "algo": policy.algo,
            "spacing_mm": args.spacing,
            "start_mm": args.start,
            "target_mm": args.target,
        },
    )
    length = float(s[-1])
    print(
        f"planned path: {len(plan.raw_mm)} cells -> {len(smooth)} points, {length:.1f} mm, "
        f"reached target: {plan.reached}"
    )
    if cmp is not None:
        print(
            f"min curvature radius [mm]: linear {cmp.linear_mm:.3f}, cubic {cmp.cubic_mm:.3f}, "
            f"convolution + cubic {cmp.conv_cubic_mm:.3f}"
        )
    print(f"outputs: {out.resolve()}")
    return 0 if plan.reached else 1


# --------------------------------------------------------------------------- study
def cmd_study(args: argparse.Namespace) -> int:
    from cosurg.study.protocol import StudyConfig, parse_modes
    from cosurg.study.runner import StudyTerminated, run_study

    if args.participants < 1:
        raise ConfigError(f"--participants: {args.participants}; expected >= 1")
    if args.workers < 1:
        raise ConfigError(f"--workers: {args.workers}; expected >= 1")
    modes = parse_modes(args.modes)
    config = StudyConfig(participants=args.participants, seed=args.seed, modes=modes)
    try:
        res = run_study(
            config, args.out, resume=args.resume, workers=args.workers, sweep=args.sweep
        )
    except StudyTerminated as exc:  # SIGTERM, like Ctrl-C: one line, finished trials kept
        print(f"cosurg: {exc}", file=sys.stderr)
        return 143
    print(f"study: {res.n_run} of {res.n_trials} trials run in {res.wall_s:.1f} s")
    print(f"database: {res.db_path.resolve()}")
    if res.report_path is not None:
        print(f"report: {res.report_path.resolve()}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from cosurg.study.export import export

    for path in export(args.db, fmt=args.format, out_dir=args.out):
        print(path)
    return 0


# --------------------------------------------------------------------------- sweep, power
def _executor_args(args: argparse.Namespace) -> dict[str, Any]:
    if args.workers < 1:
        raise ConfigError(f"--workers: {args.workers}; expected >= 1")
    return {"executor": args.executor, "workers": args.workers, "address": args.ray_address}


def cmd_sweep(args: argparse.Namespace) -> int:
    from cosurg.study.sweep import run_sweep
    from cosurg.study.sweep_spec import load_spec

    spec = load_spec(args.spec, studies=args.studies, seed=args.seed)  # checked before any work
    print(
        f"sweep: {len(spec.points)} points x {spec.studies} studies, seed {spec.seed}",
        file=sys.stderr,
    )
    files = run_sweep(spec, args.out, resume=args.resume, **_executor_args(args))
    for name, path in files.items():
        print(f"{name}: {path.resolve()}")
    return 0


def cmd_power(args: argparse.Namespace) -> int:
    from cosurg.study.power import describe, parse_range, run_power
    from cosurg.study.sweep_spec import load_base

    ns = parse_range(args.participants)
    if args.seed < 0:
        raise ConfigError(f"--seed: {args.seed}; expected an integer >= 0")
    base = load_base(args.config) if args.config else None
    res = run_power(
        ns, args.studies, args.out, seed=args.seed, findings=args.finding, base=base,
        resume=args.resume, **_executor_args(args),
    )  # fmt: skip
    for line in describe(res, ns):
        print(line)
    return 0


def _add_executor(p: argparse.ArgumentParser) -> None:
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument("--workers", type=int, default=2, help="local processes / Ray CPUs (2)")
    p.add_argument("--ray-address", metavar="ADDR", help="HOST:PORT or auto (default: local)")
    p.add_argument("--resume", action="store_true", help="run only the studies not yet stored")


# --------------------------------------------------------------------------- live, view
def cmd_live(args: argparse.Namespace) -> int:
    from cosurg.live.session import SessionConfig, run_session

    res = run_session(
        SessionConfig(
            participant=args.participant,
            out_dir=Path(args.out),
            device=args.device,
            protocol=args.protocol,
            task=args.task,
            mode=args.mode,
            path=args.trial,
            robot=args.robot,
            port=args.port,
            udp_port=args.udp_port,
            rate_hz=args.rate_hz,
            autostart=args.autostart,
            questionnaire=not args.no_questionnaire,
            resume=args.resume,
        )
    )
    print(
        f"live: {res.n_done} trial(s) done, {res.n_aborted} aborted in this run "
        f"({res.n_trials} in the session); questionnaire "
        f"{'stored' if res.answered else 'not answered'}"
    )
    print(f"database: {res.db_path.resolve()}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from cosurg.live.replay_view import serve_replay

    serve_replay(args.db, trial=args.trial, port=args.port)
    return 0


# --------------------------------------------------------------------------- serve-crtk
def cmd_serve_crtk(args: argparse.Namespace) -> int:
    from cosurg.robot.crtk.server import run_from_args

    return run_from_args(args)


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosurg", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"cosurg {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    learn = sub.add_parser("learn", help="learn a reward and policy from demonstrations (IRL)")
    learn.add_argument(
        "--demo",
        nargs="+",
        action="extend",
        required=True,
        metavar="FILE|bundled:N",
        help="one or more demonstrations (CSV or NPZ files, or bundled:1..4); repeatable",
    )
    learn.add_argument(
        "--joint",
        action="store_true",
        help="learn one reward from all demonstrations (one task; their ends must agree)",
    )
    learn.add_argument("--algo", choices=("deep", "linear", "both"), default="both")
    learn.add_argument("--estimator", choices=("exact", "sampled"), default="exact")
    learn.add_argument("--out", required=True, metavar="DIR")
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--iterations", type=int, help="reward updates (exact estimator)")
    learn.add_argument("--episodes", type=int, help="Q-learning episodes (sampled estimator)")
    learn.add_argument("--grid", type=int, default=22, help="cells per axis (default 22)")
    learn.add_argument("--connectivity", type=int, choices=(26, 6), default=26)
    learn.set_defaults(func=cmd_learn)

    plan = sub.add_parser("plan", help="roll out a learned policy into a smoothed path (Fig. 2)")
    plan.add_argument(
        "--policy",
        required=True,
        metavar="DIR",
        help="an output of 'cosurg learn' (DIR, DIR/deep or DIR/linear)",
    )
    plan.add_argument("--out", required=True, metavar="DIR")
    plan.add_argument("--start", metavar="X,Y,Z", help="start [mm] (default: the policy's start)")
    plan.add_argument("--target", metavar="X,Y,Z", help="target [mm] (default: the policy's)")
    plan.add_argument("--spacing", type=float, default=0.25, help="resampling spacing [mm]")
    plan.set_defaults(func=cmd_plan)

    study = sub.add_parser("study", help="run the simulated user study and write report.html")
    study.add_argument("--participants", type=int, default=5)
    study.add_argument("--out", required=True, metavar="DIR")
    study.add_argument("--seed", type=int, default=0)
    study.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted study from its next unfinished trial",
    )
    study.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    study.add_argument(
        "--modes",
        default="none,simple,auto",
        metavar="M,M,...",
        help="arbitration modes to compare, comma-separated (default none,simple,auto; "
        "e.g. none,simple,auto,learned:policy.npz)",
    )
    study.add_argument(
        "--sweep",
        metavar="DIR",
        help="a finished `cosurg sweep` folder, shown in the report's section "
        "'What it takes to reproduce the paper'",
    )
    study.set_defaults(func=cmd_study)

    sweep = sub.add_parser("sweep", help="run K simulated studies per point of a spec (TOML)")
    sweep.add_argument("spec", metavar="SPEC.toml")
    sweep.add_argument("--out", required=True, metavar="DIR")
    sweep.add_argument("--studies", type=int, metavar="K", help="studies per point (spec's)")
    sweep.add_argument("--seed", type=int, help="sweep seed (default: the spec's, else 0)")
    _add_executor(sweep)
    sweep.set_defaults(func=cmd_sweep)

    power = sub.add_parser("power", help="power of each finding against the participants N")
    power.add_argument(
        "--participants", required=True, metavar="A..B", help="e.g. 3..20, 4..20:4 or 5,10,20"
    )
    power.add_argument("--studies", type=int, default=200, metavar="K", help="per N (200)")
    power.add_argument("--out", required=True, metavar="DIR")
    power.add_argument("--seed", type=int, default=0)
    power.add_argument("--finding", nargs="+", action="extend", metavar="NAME")
    power.add_argument("--config", metavar="SPEC.toml", help="a spec whose [base] is used")
    _add_executor(power)
    power.set_defaults(func=cmd_power)

    exp = sub.add_parser("export", help="export a study database as CSV or Parquet")
    exp.add_argument("db", metavar="DB")
    exp.add_argument("--format", choices=("csv", "parquet"), default="csv")
    exp.add_argument("--out", metavar="DIR", help="output directory (default: next to DB)")
    exp.set_defaults(func=cmd_export)

    live = sub.add_parser("live", help="run a participant's session live, with the page")
    live.add_argument("--participant", required=True, metavar="ID", help="e.g. P01")
    live.add_argument("--out", required=True, metavar="DIR")
    live.add_argument(
        "--device",
        required=True,
        metavar="udp|spacemouse|gamepad|browser|simulated|replay:FILE",
    )
    live.add_argument("--protocol", choices=("full", "single"), default="full")
    live.add_argument("--task", type=int, choices=(1, 2), default=1, help="single: task")
    live.add_argument("--mode", choices=("none", "simple", "auto"), default="auto")
    live.add_argument("--trial", type=int, choices=(1, 2, 3, 4), default=1, help="single: path")
    live.add_argument("--robot", default="kinematic", help="a registered robot backend")
    live.add_argument("--port", type=int, default=8080, help="viewer port (127.0.0.1)")
    live.add_argument("--udp-port", type=int, default=9870, help="udp device port (127.0.0.1)")
    live.add_argument("--rate-hz", type=float, default=100.0, help="control rate (default 100)")
    live.add_argument("--autostart", action="store_true", help="start trials without Start")
    live.add_argument("--no-questionnaire", action="store_true")
    live.add_argument("--resume", action="store_true", help="continue at the next trial")
    live.set_defaults(func=cmd_live)

    view = sub.add_parser("view", help="replay recorded trials in the browser")
    view.add_argument("db", metavar="DB")
    view.add_argument("--trial", type=int, metavar="N", help="trial id to open first")
    view.add_argument("--port", type=int, default=8080)
    view.set_defaults(func=cmd_view)

    crtk = sub.add_parser("serve-crtk", help="serve the simulated PSM as a CRTK arm over ROS")
    from cosurg.robot.crtk.server import add_arguments as _crtk_arguments

    _crtk_arguments(crtk)
    crtk.set_defaults(func=cmd_serve_crtk)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if getattr(args, "grid", 1) < 1:
            raise ConfigError(f"--grid: {args.grid}; expected a positive cell count")
        return int(args.func(args))
    except CosurgError as exc:
        print(f"cosurg: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # an output path the user gave cannot be written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"cosurg: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cosurg: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
