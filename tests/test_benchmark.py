"""The benchmark: common episodes, resumption, worker count, and tables that match the records."""

import csv
import os

import pytest

from evaluate.benchmark import BenchmarkError, benchmark
from train.jobs.outputs import OutputDir, OutputError

TIMING = {"decision_ms_median", "decision_ms_p95"}


def _table(path):
    with open(path) as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "a"
    summary = benchmark(["mpc-cv", "idm"], [0.6, 1.0], episodes=130, seed=7, out=out, progress=False)
    return out, summary


@pytest.mark.slow
def test_every_row_sees_the_same_episodes(run):
    out, _ = run
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    by_row = {}
    for r in rows:
        by_row.setdefault((r["agent"], r["rho"]), []).append(r["seed"])
    seeds = list(by_row.values())
    assert len(seeds) == 3 and all(s == seeds[0] for s in seeds) and seeds[0] == [str(7 + i) for i in range(130)]


@pytest.mark.slow
def test_tables_agree_with_the_episode_records(run):
    out, summary = run
    with open(out / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    for row in summary["rows"]:
        rho = "" if row["rho"] is None else str(row["rho"])
        mine = [r for r in rows if r["agent"] == row["agent"] and r["rho"] == rho]
        assert row["safe"] == sum(r["unsafe"] == "False" for r in mine)
        assert row["collision_pct"] == pytest.approx(100 * sum(r["collision"] == "True" for r in mine) / len(mine))
        assert f"{row['safe']}/{row['episodes']}" in (out / "table.md").read_text()
    assert [r["safe"] for r in _table(out / "table.csv")] == [str(r["safe"]) for r in summary["rows"]]


@pytest.mark.slow
def test_resume_and_workers_give_the_same_table(run, tmp_path):
    out, _ = run
    import shutil

    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    for chunk in list((resumed / "chunks").glob("mpc-cv_rho1.0*"))[:1] + list((resumed / "chunks").glob("idm*"))[1:]:
        chunk.unlink()  # as if the run had been interrupted
    benchmark(["mpc-cv", "idm"], [0.6, 1.0], episodes=130, seed=7, out=resumed, progress=False)
    assert _table(resumed / "table.csv") == _table(out / "table.csv")
    parallel = tmp_path / "parallel"
    before = dict(os.environ)
    benchmark(["mpc-cv", "idm"], [0.6, 1.0], episodes=130, seed=7, workers=2, out=parallel, progress=False)
    assert _table(parallel / "table.csv") == _table(out / "table.csv")
    assert dict(os.environ) == before  # the workers' single-thread settings do not leak into the caller


def test_ipopt_loop_check_agrees_with_the_batched_path(tmp_path):
    summary = benchmark(["mpc-cv"], [0.6], episodes=4, seed=3, out=tmp_path, progress=False, check_ipopt=4)
    check = summary["ipopt_check"]
    assert check["same_outcomes"] == 4 and check["speed_ratio"] > 0


@pytest.mark.slow
def test_ray_backend_gives_the_process_pool_table(tmp_path):
    pytest.importorskip("ray")
    local = benchmark(["mpc-cv", "idm"], [0.6], episodes=30, seed=11, workers=2, out=tmp_path / "local", progress=False)
    ray_run = benchmark(
        ["mpc-cv", "idm"], [0.6], episodes=30, seed=11, workers=2, out=tmp_path / "ray", progress=False, backend="ray"
    )
    assert _table(tmp_path / "ray" / "table.csv") == _table(tmp_path / "local" / "table.csv")
    assert [r["safe"] for r in ray_run["rows"]] == [r["safe"] for r in local["rows"]]
    assert (tmp_path / "ray" / "episodes.csv").read_text() == (tmp_path / "local" / "episodes.csv").read_text()


def test_an_unreachable_ray_cluster_is_a_clear_error(tmp_path):
    pytest.importorskip("ray")
    import socket

    with socket.socket() as s:  # a local port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ValueError, match=f"no Ray cluster answers at --ray-address 127.0.0.1:{port}"):
        benchmark(["idm"], [0.6], episodes=1, out=tmp_path, backend="ray", ray_address=f"127.0.0.1:{port}")


def test_unknown_backend_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown backend 'dask'"):
        benchmark(["idm"], [0.6], episodes=1, out=tmp_path, backend="dask")


def _csv_without_timing(path):
    with open(path) as f:
        return [[v for k, v in row.items() if k not in TIMING] for row in csv.DictReader(f)]


@pytest.mark.slow
def test_a_run_grown_into_the_same_out_is_the_clean_run(tmp_path):
    grown, clean = tmp_path / "grown", tmp_path / "clean"
    benchmark(["idm", "mpc-cv"], [0.6], episodes=150, seed=5, out=grown, progress=False)
    benchmark(["idm", "mpc-cv"], [0.6], episodes=300, seed=5, out=grown, progress=False)
    benchmark(["idm", "mpc-cv"], [0.6], episodes=300, seed=5, out=clean, progress=False)
    assert (grown / "episodes.csv").read_bytes() == (clean / "episodes.csv").read_bytes()
    assert _csv_without_timing(grown / "table.csv") == _csv_without_timing(clean / "table.csv")
    assert [r[2] for r in _csv_without_timing(grown / "table.csv")] == ["300", "300"]
    stale = [p.name for p in (grown / "chunks").glob("*_105-154_*")]
    assert len(stale) == 2  # the partial chunks of the first run stay on disk, unused


def test_a_corrupt_or_empty_chunk_is_refused_by_name(tmp_path):
    benchmark(["idm"], [0.6], episodes=20, out=tmp_path, progress=False)
    chunk = next((tmp_path / "chunks").glob("idm_*.json"))
    text = chunk.read_text()
    chunk.write_text(text[: len(text) // 2])
    with pytest.raises(BenchmarkError, match=f"{chunk.name}: corrupt benchmark chunk"):
        benchmark(["idm"], [0.6], episodes=20, out=tmp_path, progress=False)
    chunk.write_text('{"key": "x", "records": [], "decision_s": []}')
    with pytest.raises(BenchmarkError, match=f"{chunk.name}: not the chunk its name says"):
        benchmark(["idm"], [0.6], episodes=20, out=tmp_path, progress=False)


def test_a_second_run_on_a_locked_out_is_refused(tmp_path):
    with OutputDir(tmp_path, "benchmark"), pytest.raises(OutputError, match="in use by another merge-ramp command"):
        benchmark(["idm"], [0.6], episodes=5, out=tmp_path, progress=False)
    assert not (tmp_path / "chunks").exists()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"episodes": 0}, "episodes must be an integer >= 1"),
        ({"episodes": -5}, "episodes must be an integer >= 1"),
        ({"workers": 0}, "workers must be an integer >= 1"),
        ({"ray_address": "auto"}, "--ray-address is for --backend ray"),
        ({"rhos": [7.0]}, r"rho must be in \[0, 5\] s"),
        ({"agents": ["nope"]}, "unknown agent 'nope'"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(tmp_path, kwargs, message):
    args = {"agents": ["idm"], "rhos": [0.6], "episodes": 5, "out": tmp_path / "out", "progress": False, **kwargs}
    with pytest.raises(ValueError, match=message):
        benchmark(**args)
    assert not (tmp_path / "out").exists()


def test_warm_up_tasks_run_on_the_pool_before_its_tasks(tmp_path):
    from pathlib import Path

    from train.jobs.executor import run_tasks

    markers = [tmp_path / "a", tmp_path / "b"]
    seen = dict(run_tasks(os.path.exists, markers * 3, workers=2, warmup=(Path.touch, markers)))
    assert all(seen.values()) and len(seen) == 6


def test_an_unknown_kernel_group_is_refused():
    from evaluate.warmup import warm

    with pytest.raises(ValueError, match="unknown kernel group 'gpu'"):
        warm("gpu")


@pytest.mark.slow
def test_ais_rows_do_not_depend_on_the_workers(tmp_path):
    """The AIS forward pass uses no BLAS, whose thread count (one in a worker, a core each here)
    would change its products' last bits."""
    tables = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        benchmark(["impc-ais-safe"], [0.6], episodes=130, seed=3, workers=workers, out=out, progress=False)
        tables.append(_table(out / "table.csv"))
    assert tables[0] == tables[1]
