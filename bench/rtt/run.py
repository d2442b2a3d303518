"""Alternate the ping-pong variants, R repetitions of N round trips each, and summarise.

    .venv/bin/python bench/rtt/run.py --reps 5 --n 5000

It builds the C side (build.sh, into a temporary folder) and runs every pair inside a private
network namespace it creates (``unshare -n``; DDS cannot leave it).

Each repetition starts a fresh pong and ping pair per variant (in a fixed order, so the variants
interleave in time and share the machine's load). Prints one line per run and a table:
the mean round trip of each run (wall time / N), best-of and median over the repetitions, the
median of the per-round-trip times, the CPU ms per message of each side, and the ratio to 'single'.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
VENV = Path(os.environ.get("VENV", HERE.parents[1] / ".venv"))
PY = str(VENV / "bin" / "python")
WORK = Path(os.environ.get("TMPDIR", "/tmp")) / "ncs_rtt"
C = str(WORK / "rcl_pingpong")

# variant -> (ping side, pong side); a side is "c" or a py_pingpong.py MODE
VARIANTS = {
    "single": ("single", "single"),
    "singlelean": ("singlelean", "singlelean"),
    "events": ("events", "events"),
    "rawsingle": ("rawsingle", "rawsingle"),
    "rawevents": ("rawevents", "rawevents"),
    "loop": ("loop", "loop"),
    "rawloop": ("rawloop", "rawloop"),
    "c": ("c", "c"),
    "c-ping/events-pong": ("c", "events"),
}


def env():
    e = {k: v for k, v in os.environ.items() if not k.startswith("_ROS_WHEELS")}
    site = VENV / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
    libs = [str(VENV / "lib")] + sorted(str(p) for p in site.glob("ros_*.libs"))
    e.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID="57", ROS_LOG_DIR=str(WORK / "log"))
    e_c = dict(e, LD_LIBRARY_PATH=":".join(libs))
    return e, e_c


def cmd(side, role, n, depth):
    if side == "c":
        return [C, role, str(n), str(depth)]
    return [PY, str(HERE / "py_pingpong.py"), role, str(n), side, str(depth)]


def parse(out):
    d = {}
    for ln in out.splitlines():
        p = ln.split()
        if p and p[0] in ("RTT", "CPU"):
            d[p[0]] = [float(x) for x in p[1:]]
    return d


def one(variant, n, depth):
    e_py, e_c = env()
    ps, qs = VARIANTS[variant]
    pong = subprocess.Popen(cmd(qs, "pong", n, depth), env=e_c if qs == "c" else e_py,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        r = subprocess.run(cmd(ps, "ping", n, depth), env=e_c if ps == "c" else e_py,
                           capture_output=True, text=True, timeout=120)
        qo, qe = pong.communicate(timeout=30)
    finally:
        if pong.poll() is None:
            pong.kill()
            pong.wait()
    a, b = parse(r.stdout), parse(qo)
    if "RTT" not in a:
        raise RuntimeError(f"{variant}: ping failed rc={r.returncode}: {r.stdout} {r.stderr[-2000:]} / pong rc={pong.returncode} {qo} {qe[-2000:]}")
    return {"variant": variant, "mean": a["RTT"][0], "median": a["RTT"][1], "p90": a["RTT"][2],
            "cpu_ping": a["CPU"][0], "cpu_pong": b.get("CPU", [float("nan")])[0],
            "load": os.getloadavg()[0]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--depth", type=int, default=10)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--json", default=str(WORK / "results.json"))
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if not a.inner:  # build the C side, then run everything in a private network namespace
        subprocess.run(["bash", str(HERE / "build.sh"), C], check=True, stdout=subprocess.DEVNULL)
        inner = " ".join([sys.executable, str(Path(__file__).resolve()), "--inner", *sys.argv[1:]])
        sys.exit(subprocess.run(["unshare", "-n", "bash", "-c", f"ip link set lo up && exec {inner}"]).returncode)
    vs = a.variants.split(",")
    rows = []
    print(f"# {time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime())} UTC, N={a.n}, reps={a.reps}, depth={a.depth}, "
          f"nproc={os.cpu_count()}", flush=True)
    for rep in range(a.reps):
        for v in vs:
            res = one(v, a.n, a.depth)
            res["rep"] = rep
            rows.append(res)
            print(f"rep {rep} {v:20s} mean {res['mean']:.3f}  median {res['median']:.3f}  p90 {res['p90']:.3f} ms  "
                  f"cpu ping {res['cpu_ping']:.3f} pong {res['cpu_pong']:.3f} ms/msg  load {res['load']:.2f}",
                  flush=True)
    Path(a.json).write_text(json.dumps(rows, indent=1))
    summ = {}
    for v in vs:
        rs = [r for r in rows if r["variant"] == v]
        summ[v] = {
            "best_mean": min(r["mean"] for r in rs),
            "med_mean": statistics.median(r["mean"] for r in rs),
            "med_median": statistics.median(r["median"] for r in rs),
            "best_median": min(r["median"] for r in rs),
            "cpu": statistics.median(r["cpu_ping"] + r["cpu_pong"] for r in rs),
        }
    base = summ.get("single")
    print("\nvariant               mean RTT ms (best / median of runs)   per-trip median ms (best / median)  "
          "CPU ms per round trip (both sides)   ratio to single (median of mean, median of median, CPU)")
    for v, s in summ.items():
        ratio = (f"{s['med_mean'] / base['med_mean']:.2f}  {s['med_median'] / base['med_median']:.2f}  "
                 f"{s['cpu'] / base['cpu']:.2f}") if base else "-"
        print(f"{v:20s}  {s['best_mean']:7.3f} / {s['med_mean']:7.3f}               {s['best_median']:7.3f} / "
              f"{s['med_median']:7.3f}               {s['cpu']:7.3f}                         {ratio}")
    print("\n4 hops per period = 2 round trips: ms per period and s per 4000 periods (from median of mean RTT, "
          "from median per-trip RTT):")
    for v, s in summ.items():
        print(f"{v:20s}  {2 * s['med_mean']:.3f} ms -> {8 * s['med_mean']:.2f} s;   "
              f"{2 * s['med_median']:.3f} ms -> {8 * s['med_median']:.2f} s")


if __name__ == "__main__":
    main()
