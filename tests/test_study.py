"""The paper study end to end in quick mode, and the ncs tune / simulate commands."""
from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ncs_cli.cli import main as ncs
from ncs_tuner.study import ALL_ALGS, PENALTY, Budget, default_jobs, paper_runs, run_study

from conftest import paper_tables


def test_study_covers_every_table_row():
    runs = paper_runs(paper_tables())
    keys = {r.key for r in runs}
    assert len(keys) == len(runs)
    tables = {r.table for r in runs}
    assert {"Table 1", "Table 2", "Table 3", "Table 4", "Table 5"} <= tables
    assert sum(r.table == "Table 2" and r.algorithm != "scipy" for r in runs) == 6
    assert sum(r.algorithm == "scipy" for r in runs) == 3
    assert any(r.key == "t4_pid_search" for r in runs)


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    budget = Budget(pop_size=6, generations=3, repeats=2, reeval_seeds=6, select_seeds=4)
    res = run_study(out, budget=budget, verbose=False, only=["t1_", "t2_de-rand-1", "t2_ga", "t4_pid", "t5_lag"])
    return out, res


def test_quick_study_writes_report_csv_plots_and_claims(quick_study):
    out, res = quick_study
    md = (out / "report.md").read_text()
    assert "## Table 1" in md and "## Table 2" in md and "The paper's claims, checked" in md
    assert "49.2056" in md  # the paper's number, side by side
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == len(res["records"]) >= 6
    by_key = {r["key"]: r for r in res["records"]}
    for r in rows:  # the CSV is the records'
        rec = by_key[r["run"]]
        lo, J, hi = (float(r[k]) for k in ("J_reeval_ci_lo", "J_reeval", "J_reeval_ci_hi"))
        assert J == pytest.approx(rec["J_reeval"], rel=1e-9)
        assert [lo, hi] == pytest.approx(rec["J_reeval_ci"], rel=1e-9)
        if r["table"] == "Table 1":  # no random network: every seed gives the same J
            assert lo == pytest.approx(J, rel=1e-12) and hi == pytest.approx(J, rel=1e-12)
        else:                        # the seeds draw the network: J varies, the CI has a width
            assert lo < J < hi
    pngs = list(out.glob("convergence_*.png"))
    assert pngs and all(p.stat().st_size > 5000 for p in pngs)
    claims = json.loads((out / "claims.json").read_text())
    assert claims == res["claims"]
    assert {c["where"] for c in claims} >= {"Table 1", "Table 2", "Table 4", "Table 5"}
    for c in claims:  # each verdict is the one the records call for
        assert c["verdict"] == expected_verdict(c, res["records"]), c
        assert f"| {c['claim']} | {c['where']} | {c['measured']} | {c['verdict']} |" in md
    for rec in res["records"]:  # each record's history is the search's own, generation by generation
        assert [h["gen"] for h in rec["history"]] == list(range(4))


def expected_verdict(claim: dict, records: list[dict]) -> str:
    """The verdict a claim of ``ncs study`` must carry, stated here from the run records."""
    rows = [r for r in records if r["table"] == claim["where"]]
    if claim["claim"].startswith("DE variants"):
        de = [r for r in rows if r["algorithm"].startswith("DE/")]
        (ga,) = [r for r in rows if r["algorithm"] == "GA"]
        best = min(de, key=lambda r: r["J_reeval"])
        if best["J_reeval"] >= PENALTY and ga["J_reeval"] >= PENALTY:
            return "inconclusive: every candidate diverged (budget too small)"
        if not any(r["J_reeval"] < ga["J_reeval"] for r in de):
            return "not supported"
        return "supported (CIs separate)" if best["J_reeval_ci"][1] < ga["J_reeval_ci"][0] else "supported (CIs overlap)"
    if claim["claim"].startswith("For P2"):
        (pid,) = [r for r in records if r["key"] == "t4_pid_search"]
        fop = [r for r in rows if r["algorithm"] in ALL_ALGS]
        if fop and min(r["J_reeval"] for r in fop) >= PENALTY:
            return "inconclusive: the FOPID search diverged too (budget too small)"
        stable = pid["J_reeval"] < PENALTY and pid.get("diverged_fraction", 0) == 0
        return "not supported: the search found a stabilising PID" if stable else "supported"
    if claim["claim"].startswith("For FOPTD"):
        bad = [r for r in rows if r["J_reeval"] >= PENALTY or r.get("diverged_fraction", 0) > 0]
        if bad:
            return f"inconclusive: {len(bad)} of {len(rows)} tuned loops diverged (budget too small)"
        small = [r["x"][2] <= 0.1 * max(r["x"][:2]) or (len(r["x"]) == 5 and r["x"][4] <= 0.2) for r in rows]
        return "supported" if all(small) else "not supported for every row"
    if claim["claim"].startswith("Stochastic delay"):
        return "judged by Fig. 5's delay-bound sweep (`ncs study figures`, claims.md)"
    raise AssertionError(f"a claim this test does not know: {claim['claim']}")


def _rec(key, table, algorithm, J, ci=None, x=(1.0, 1.0, 0.0), **kw):
    return {"key": key, "table": table, "algorithm": algorithm, "J_reeval": J,
            "J_reeval_ci": list(ci or (J - 0.1, J + 0.1)), "x": list(x), "nfev": 10, "diverged_fraction": 0.0, **kw}


def test_claim_verdicts_turn_with_the_records():
    """check_claims on made-up records, each comparison both ways: the verdict follows."""
    from ncs_tuner.study import check_claims
    budget = Budget(pop_size=6, generations=3, repeats=2, reeval_seeds=6, select_seeds=4)

    def verdicts(records):
        got = check_claims(records, budget)
        for c in got:
            assert c["verdict"] == expected_verdict(c, records), c
        return {(c["claim"][:12], c["where"]): c["verdict"] for c in got}

    t5 = dict(plant="lag_dominated", controller="pid")
    cases = [
        [_rec("a", "Table 2", "DE/rand/1", 50.0, (49.9, 50.1)), _rec("g", "Table 2", "GA", 52.0, (51.9, 52.1))],
        [_rec("a", "Table 2", "DE/rand/1", 50.0, (49.0, 51.0)), _rec("g", "Table 2", "GA", 50.5, (49.5, 51.5))],
        [_rec("a", "Table 2", "DE/rand/1", 53.0), _rec("g", "Table 2", "GA", 52.0)],
        [_rec("a", "Table 2", "DE/rand/1", 2e5), _rec("g", "Table 2", "GA", 3e5)],
        [_rec("t4_pid_search", "Table 4 (PID)", "DE/rand/1", 506.0)],
        [_rec("t4_pid_search", "Table 4 (PID)", "DE/rand/1", 506.0, diverged_fraction=0.2)],
        [_rec("t4_pid_search", "Table 4 (PID)", "DE/rand/1", 2e5), _rec("f", "Table 4", "DE/rand/1", 3e5)],
        [_rec("t5", "Table 5", "GA", 41.0, x=(0.8, 0.9, 0.01), **t5)],
        [_rec("t5", "Table 5", "GA", 41.0, x=(0.8, 0.9, 0.5), **t5)],
        [_rec("t5", "Table 5", "GA", 41.0, x=(0.8, 0.9, 0.5, 1.0, 0.1), **t5)],
        [_rec("t5", "Table 5", "GA", 41.0, x=(0.8, 0.9, 0.01), **{**t5, "diverged_fraction": 0.1})],
    ]
    got = [verdicts(r) for r in cases]
    assert [next(iter(g.values())) for g in got] == [
        "supported (CIs separate)", "supported (CIs overlap)", "not supported",
        "inconclusive: every candidate diverged (budget too small)",
        "not supported: the search found a stabilising PID", "supported",
        "inconclusive: the FOPID search diverged too (budget too small)",
        "supported", "not supported for every row", "supported",
        "inconclusive: 1 of 1 tuned loops diverged (budget too small)"]


def test_study_results_do_not_depend_on_how_many_runs_go_at_once(quick_study, tmp_path):
    """The fixture ran its runs two at a time in worker processes (one engine thread each); the
    same runs one after the other in this process give the same gains, J and histories."""
    out, res = quick_study
    assert res["jobs"] == min(len(res["records"]), default_jobs())
    budget = Budget(pop_size=6, generations=3, repeats=2, reeval_seeds=6, select_seeds=4)
    serial = run_study(tmp_path, budget=budget, verbose=False, only=["t2_de-rand-1", "t5_lag"], jobs=1)
    assert serial["jobs"] == 1
    by_key = {r["key"]: r for r in res["records"]}
    for r in serial["records"]:
        assert r["x"] == by_key[r["key"]]["x"] and r["J_reeval"] == by_key[r["key"]]["J_reeval"]
        def strip(h):
            return [{k: v for k, v in g.items() if k != "seconds"} for g in h]
        assert strip(r["history"]) == strip(by_key[r["key"]]["history"])


def test_seed_spread_repeats_a_run_and_its_seed_0_is_the_study_run(quick_study, tmp_path):
    from ncs_core.errors import NCSValueError
    from ncs_tuner.study import seed_spread
    out, res = quick_study
    budget = Budget(pop_size=6, generations=3, repeats=2, reeval_seeds=6, select_seeds=4)
    sp = seed_spread(tmp_path, ["t5_lag_dominated_pid"], seeds=2, budget=budget)
    (row,) = sp["rows"]
    study_J = {r["key"]: r["J_reeval"] for r in res["records"]}["t5_lag_dominated_pid"]
    assert row["J_reeval"][0] == study_J and row["J_reeval"][1] != study_J
    assert "t5_lag_dominated_pid" in (tmp_path / "spread.md").read_text()
    with pytest.raises(NCSValueError, match="run key"):
        seed_spread(tmp_path, ["no_such_run"], seeds=1, budget=budget)


def test_study_refuses_a_bad_jobs_count(tmp_path):
    from ncs_core.errors import NCSValueError
    with pytest.raises(NCSValueError, match="jobs"):
        run_study(tmp_path, quick=True, verbose=False, only=["t1_no"], jobs=0)


def test_quick_study_resumes_from_finished_runs(quick_study):
    out, res = quick_study
    budget = Budget(pop_size=6, generations=3, repeats=2, reeval_seeds=6, select_seeds=4)
    files = sorted((out / "runs").glob("*.json"))
    assert len(files) == len(res["records"])
    before = {f.name: (f.stat().st_ino, f.stat().st_mtime_ns) for f in files}
    again = run_study(out, budget=budget, verbose=False, only=["t1_", "t2_de-rand-1", "t2_ga", "t4_pid", "t5_lag"])
    assert [r["J_reeval"] for r in again["records"]] == [r["J_reeval"] for r in res["records"]]
    # every finished run was loaded, none recomputed: its record file is the same file, unwritten
    after = {f.name: (f.stat().st_ino, f.stat().st_mtime_ns) for f in sorted((out / "runs").glob("*.json"))}
    assert after == before


def test_ncs_tune_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "tune"
    rc = ncs(["tune", "--plant", "P1", "--controller", "pid", "--algorithm", "rand1", "--generations", "3",
              "--population", "6", "--repeats", "2", "--reeval-seeds", "5", "--select-seeds", "3", "--horizon", "10",
              "--bounds", "0", "10", "0", "10", "0", "1", "--out", str(out)])  # bounds a 3-generation run stabilises in
    assert rc == 0
    text = capsys.readouterr().out
    assert "J re-evaluated on 5 fresh seeds" in text and "on 3 selection seeds" in text
    d = json.loads((out / "result.json").read_text())
    assert len(d["x"]) == 3 and d["nfev"] == 6 * (1 + 2 * 3) and d["select_seeds"] == 3  # paired DE: targets re-scored
    assert (out / "response.png").stat().st_size > 5000 and (out / "checkpoint.ckpt").exists()


def test_ncs_simulate_cli(tmp_path, capsys):
    rc = ncs(["simulate", "--params", "2.598", "1.330", "0.049", "--seeds", "5", "--horizon", "10",
              "--out", str(tmp_path)])
    assert rc == 0
    assert "95% CI" in capsys.readouterr().out
    s = json.loads((tmp_path / "summary.json").read_text())
    assert len(s["J"]) == 5 and np.isfinite(s["J_mean"])


@pytest.mark.parametrize("argv,msg", [
    (["simulate", "--params", "1", "2", "3", "--drop", "2"], "drop_probability"),
    (["simulate", "--params", "1", "2", "3", "--delay", "uniform:0.2:0.1"], "delay bounds"),
    (["tune", "--algorithm", "DE/rand/9", "--generations", "1"], "algorithm"),
    (["tune", "--repeats", "0"], "repeats"),
    (["tune", "--select-seeds", "1", "--generations", "1"], "selection seeds"),
    (["tune", "--algorithm", "ga", "--ga-mutation-scale", "-1", "--generations", "1"], "mutation scale"),
    (["tune", "--controller", "pid", "--bounds", "0", "1", "5", "2", "0", "1"], "bounds of Ki"),
], ids=["drop", "delay", "algorithm", "repeats", "select-seeds", "ga-mutation-scale", "bounds"])
def test_cli_bad_input_is_a_clear_error(argv, msg, capsys):
    assert ncs(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and "expected" in err


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids |= {int(k) for k in (task / "children").read_text().split()}
        except OSError:
            pass
    return kids


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_killed_study_leaves_no_worker_running(tmp_path):
    """SIGKILL the study process while its runs are in worker processes: the workers stop too
    (a run that outlived its study would keep a core busy and go on writing into its folder)."""
    code = "from ncs_cli.cli import main; raise SystemExit(main())"
    p = subprocess.Popen([sys.executable, "-c", code, "study", "spread", "--only", "t3_ga", "--seeds", "4",
                          "--out", str(tmp_path / "spread")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers: set[int] = set()
        t_end = time.monotonic() + 60
        while len(workers) < 2 and time.monotonic() < t_end and p.poll() is None:
            workers = {k for k in _children(p.pid) if b"spawn_main" in _cmdline(k)}
            time.sleep(0.2)
        assert len(workers) >= 2, "the study did not start its two workers"
        time.sleep(2.0)  # past the workers' initialiser
        p.send_signal(signal.SIGKILL)
        p.wait()
        t_end = time.monotonic() + 20
        while any(_alive(w) for w in workers) and time.monotonic() < t_end:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        if p.poll() is None:
            p.kill()
