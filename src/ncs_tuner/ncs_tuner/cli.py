"""``ncs tune`` and ``ncs study paper``: registered into the ``ncs`` command by ncs_engine."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ncs_engine import simulate
from ncs_engine.cli_common import add_loop_args, loop_from_args

from .ga import CROSSOVERS, MUTATION_SCALES, MUTATIONS, RESTART
from .problem import REEVAL, TuningProblem
from .tune import ALGORITHMS, REEVAL_SEEDS, SELECT_SEEDS, algorithm_name, progress_printer, tune


def add_ga_args(p) -> None:
    """The GA's operator options (``ncs tune`` and ``ncs study``); defaults from :mod:`ncs_tuner.ga`."""
    p.add_argument("--ga-crossover", choices=CROSSOVERS, default=CROSSOVERS[0],
                   help="GA crossover: BLX-0.5 blend (default) or MATLAB's scattered")
    p.add_argument("--ga-mutation", choices=MUTATIONS, default=MUTATIONS[0],
                   help="GA mutation: Gaussian scaled by the population's spread (default) or by 0.1 of the "
                        "range, shrinking (MATLAB's mutationgaussian)")
    p.add_argument("--ga-mutation-scale", type=float, default=None, metavar="SCALE",
                   help="GA mutation step: a multiple of the population's spread for 'population' (default "
                        f"{MUTATION_SCALES['population']:g}), a fraction of the range for 'gaussian' (default "
                        f"{MUTATION_SCALES['gaussian']:g})")
    p.add_argument("--ga-restart", type=float, default=RESTART, metavar="FRACTION",
                   help=f"GA restart when every parameter's spread is below this fraction of its range "
                        f"(default {RESTART:g}; 0: never; docs/tuning.md)")


def ga_options(a: argparse.Namespace) -> dict:
    return {"ga_crossover": a.ga_crossover, "ga_mutation": a.ga_mutation, "ga_mutation_scale": a.ga_mutation_scale,
            "ga_restart": a.ga_restart}


def add_tune_args(p: argparse.ArgumentParser) -> None:
    add_loop_args(p)
    g = p.add_argument_group("tuning")
    g.add_argument("--controller", choices=("pid", "fopid"), default="fopid")
    g.add_argument("--algorithm", default="DE/rand/1",
                   help="one of: " + ", ".join(ALGORITHMS) + " (aliases: rand1, local-to-best, best1-jitter, "
                        "dither-vector, dither-generation, ga, scipy)")
    g.add_argument("--generations", type=int, default=200)
    g.add_argument("--population", type=int, default=20)
    g.add_argument("--repeats", type=int, default=10, help="episodes averaged per evaluation")
    g.add_argument("--F", type=float, default=0.85)
    g.add_argument("--CR", type=float, default=0.5)
    add_ga_args(g)
    g.add_argument("--no-crn", action="store_true", help="independent seeds per candidate (no common random numbers)")
    g.add_argument("--bounds", type=float, nargs="+", metavar="LO HI",
                   help="low/high pairs for Kp Ki Kd [lambda mu] (default: gains 0 100, orders 0 2)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--reeval-seeds", type=int, default=REEVAL_SEEDS,
                   help=f"fresh seeds on which the chosen controller is reported (default {REEVAL_SEEDS})")
    g.add_argument("--select-seeds", type=int, default=SELECT_SEEDS,
                   help=f"seeds on which the final candidates are compared to choose it (default {SELECT_SEEDS})")
    g.add_argument("--out", default="out/tune", help="folder: result.json, response.png, convergence.png, checkpoint")
    g.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint in --out")


def cmd_tune(a: argparse.Namespace) -> int:
    loop = loop_from_args(a)
    name = algorithm_name(a.algorithm)
    bounds = None
    if a.bounds is not None:
        if len(a.bounds) % 2:
            raise SystemExit(f"ncs tune: --bounds takes low/high pairs, got {len(a.bounds)} numbers")
        bounds = np.array(a.bounds).reshape(-1, 2)
    problem = TuningProblem(loop, a.controller, bounds=bounds, repeats=a.repeats, crn=not a.no_crn, seed=a.seed)
    out = Path(a.out)
    ck = out / "checkpoint.ckpt"
    if a.fresh and ck.exists():
        ck.unlink()
    if ck.exists() and name != "scipy":
        print(f"resuming from {ck}", file=sys.stderr)
    print(f"tuning {a.controller.upper()} on {loop.plant.name or 'custom'} with {name}: population "
          f"{a.population}, {a.generations} generations, {a.repeats} episodes per evaluation "
          f"({'common random numbers' if not a.no_crn else 'independent seeds'})", file=sys.stderr)
    t0 = time.perf_counter()
    rep = tune(problem, name, pop_size=a.population, generations=a.generations, F=a.F, CR=a.CR, seed=a.seed,
               callback=progress_printer(every=max(1, a.generations // 20)), checkpoint=None if name == "scipy" else ck,
               reeval_seeds=a.reeval_seeds, select_seeds=a.select_seeds,
               **(ga_options(a) if name == "GA" else {}))
    wall = time.perf_counter() - t0
    mu, lo, hi = rep.J()
    names = ["Kp", "Ki", "Kd", "lambda", "mu"][: problem.dim]
    print(f"\nbest {a.controller.upper()}: " + ", ".join(f"{n} = {x:.6g}" for n, x in zip(names, rep.x)))
    print(f"chosen among {rep.select_x.shape[0]} final candidates on {rep.select_J.shape[1]} selection seeds")
    print(f"J re-evaluated on {a.reeval_seeds} fresh seeds: {mu:.4f}  95% CI [{lo:.4f}, {hi:.4f}]")
    print(f"J in search (lowest noisy value seen, biased low): {rep.result.fun:.4f}")
    print(f"{rep.result.nfev} evaluations, {rep.result.episodes} episodes, {wall:.1f} s")
    out.mkdir(parents=True, exist_ok=True)
    d = {"loop": loop.to_dict(), "problem": problem.describe(), "wall_s": wall, **rep.to_dict()}
    tmp = out / "result.json.tmp"
    tmp.write_text(json.dumps(d, indent=1))
    tmp.replace(out / "result.json")
    from ncs_engine.plot import plot_batches
    b = simulate(loop, problem.params(rep.x), problem.seeds(REEVAL, 0, min(a.reeval_seeds, 100)), record=True)
    plot_batches([b], [f"{name} {a.controller.upper()}"], out / "response.png",
                 title=f"tuned {a.controller.upper()} on {loop.plant.name or 'custom'}: J = {mu:.3f} [{lo:.3f}, {hi:.3f}]",
                 caption="params " + ", ".join(f"{n}={x:.4g}" for n, x in zip(names, rep.x)))
    _plot_history(rep.result.history, out / "convergence.png", name)
    print(f"wrote {out / 'result.json'}, {out / 'response.png'}, {out / 'convergence.png'}")
    return 0


def _plot_history(history, path: Path, label: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([h["gen"] for h in history], [h["best"] for h in history], label=f"{label}: best")
    ax.plot([h["gen"] for h in history], [h["mean"] for h in history], lw=0.8, label="population mean")
    ax.set_yscale("log")
    ax.set_xlabel("generation")
    ax.set_ylabel("in-search mean J")
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def cmd_study(a: argparse.Namespace) -> int:
    if a.which == "figures":
        from .figures import run_figures
        res = run_figures(a.out if a.out != "out/study" else "out/figures", quick=a.quick, study_dir=a.study)
        print(f"figures ({res['wall_s']:.1f} s):")
        for p_ in res["pngs"]:
            print(f"  {p_}")
        for c in res["claims"]:
            print(f"- [{c['verdict']}] {c['claim']}: {c['measured']}")
        return 0
    ga = ga_options(a)
    if a.which == "spread":
        from .study import seed_spread
        if not a.only:
            raise SystemExit("ncs study spread: give the runs with --only (e.g. --only t3_ga t4_ga)")
        res = seed_spread(a.out if a.out != "out/study" else "out/spread", a.only, seeds=a.seeds, quick=a.quick,
                          jobs=a.jobs, ga=ga)
        for r in res["rows"]:
            w = "" if r["within"] is None else f"  within tolerance: {r['within']} of {len(r['J_reeval'])}"
            print(f"{r['key']}: J re-evaluated " + ", ".join(f"{j:.4g}" for j in r["J_reeval"]) + w)
        print(f"({res['wall_s']:.1f} s)")
        return 0
    from .study import run_study
    t0 = time.perf_counter()
    res = run_study(a.out, quick=a.quick, seed=a.seed, only=a.only, jobs=a.jobs, ga=ga)
    print(f"\nstudy finished in {time.perf_counter() - t0:.1f} s ({res['jobs']} runs at once): "
          f"{a.out}/report.md, results.csv, claims.json")
    for c in res["claims"]:
        print(f"- [{c['verdict']}] {c['claim']} ({c['where']}): {c['measured']}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("tune", help="tune a PID/FOPID by GA or DE on the noisy networked cost")
    add_tune_args(p)
    p.set_defaults(func=cmd_tune)
    p = sub.add_parser("study", help="reproduce the paper's tuning study (Tables 1-5)")
    p.add_argument("which", choices=("paper", "figures", "spread"),
                   help="paper: re-tune Tables 1-5; figures: regenerate sec. 4's figures and check the claims; "
                        "spread: repeat the --only runs with several run seeds")
    p.add_argument("--quick", action="store_true", help="small budget (seconds; what the tests run)")
    p.add_argument("--out", default="out/study")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--only", nargs="+", help="run only the runs whose key contains one of these strings")
    p.add_argument("--jobs", type=int, default=None,
                   help="runs at once, each in its own process with one engine thread (default: one per core)")
    p.add_argument("--seeds", type=int, default=5, help="spread: run seeds 0..N-1 (default 5)")
    add_ga_args(p)
    p.add_argument("--study", help="figures: use the re-tuned gains of this study folder instead of the paper's")
    p.set_defaults(func=cmd_study)
