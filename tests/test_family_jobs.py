"""The jobs across driver families: the benchmark's matrix, datasets, the falsifier and the AIS
evaluation name and use the family they are given."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from evaluate.benchmark import benchmark
from evaluate.falsify import dimensions, falsify, reset_options, search_box
from merge_env.config import make_config
from train.families import DRIVERS, driver_setting, family_of_run
from train.generate import GenerationSpec, generate


def test_family_settings_round_trip():
    for d in DRIVERS:
        env, fields = driver_setting(d)
        assert family_of_run(env, fields) == d
    with pytest.raises(ValueError, match="unknown driver family"):
        driver_setting("gipps")


def test_benchmark_matrix(tmp_path):
    out = tmp_path / "bm"
    s = benchmark(["mpc-cv", "idm", "mpc-oracle"], [1.0], 20, out=out, progress=False, drivers=["irl", "idm", "replay"])
    cells = {(r["driver"], r["agent"]): r for r in s["rows"]}
    assert ("irl", "mpc-oracle") in cells and ("idm", "mpc-oracle") not in cells  # privileged: IRL only
    assert all(r["episodes"] == 20 for r in s["rows"])
    with (out / "table.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["agent"] for r in rows] == ["mpc-cv", "idm", "mpc-oracle"]
    assert {"irl_safe_pct", "idm_cav_responsible_pct", "replay_mean_travel_time", "idm_arrived_pct"} <= set(rows[0])
    assert rows[2]["idm_safe_pct"] == ""  # the oracle's missing cells
    assert float(rows[1]["idm_safe_pct"]) == cells["idm", "idm"]["safe_pct"]
    with (out / "episodes.csv").open() as f:
        drivers = {r["driver"] for r in csv.DictReader(f)}
    assert drivers == {"irl", "idm", "replay"}
    assert (out / "safety_heatmap.png").stat().st_size > 0
    assert "| mpc-oracle ρ=1.0 | " in (out / "table.md").read_text()
    # the same seeds against different humans give different episodes
    assert cells["irl", "mpc-cv"]["mean_travel_time"] != cells["replay", "mpc-cv"]["mean_travel_time"]
    # travel time against the idm CAV's, over the seeds both finished
    with (out / "episodes.csv").open() as f:
        records = [r for r in csv.DictReader(f) if r["driver"] == "idm" and r["travel_time"]]
    times = {a: {r["seed"]: float(r["travel_time"]) for r in records if r["agent"] == a} for a in ("mpc-cv", "idm")}
    both = sorted(set(times["mpc-cv"]) & set(times["idm"]))
    ratio = np.mean([times["mpc-cv"][k] for k in both]) / np.mean([times["idm"][k] for k in both])
    assert cells["idm", "mpc-cv"]["paired_episodes"] == len(both) > 0
    assert cells["idm", "mpc-cv"]["travel_vs_idm"] == pytest.approx(ratio, rel=1e-12)
    assert cells["idm", "idm"]["travel_vs_idm"] == 1.0


def test_benchmark_refuses_env_with_drivers(tmp_path):
    with pytest.raises(ValueError, match="leave --env out"):
        benchmark(["idm"], [1.0], 2, out=tmp_path / "b", progress=False, env="MergeRampSumo-v0", drivers=["idm"])


def test_generate_with_a_family(tmp_path):
    spec = GenerationSpec("exploratory", 20, seed=5, chunk_size=10, config={"driver": "idm"})
    s = generate(spec, tmp_path / "ds", progress=False)
    assert s["episodes"] == 20
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["spec"]["config"] == {"driver": "idm"}
    from train.dataset import load_dataset

    data = load_dataset(tmp_path / "ds")
    assert np.all(np.isnan(data.episodes["driver"]))  # an IDM driver has no IRL weights
    assert "metric_cav_responsible" in data.episodes


@pytest.mark.parametrize("driver", ["idm", "replay-reactive"])
def test_falsify_searches_a_familys_parameters(tmp_path, driver):
    config = make_config(driver=driver)
    dims = dimensions(driver, config)
    lows, highs = search_box(config, driver)
    assert len(dims) == len(lows) == len(highs)
    options = reset_options((lows + highs) / 2, config, driver)
    assert set(options["driver"]) == ({"log", "offset"} if driver.startswith("replay") else set(dims[4:]))
    s = falsify("mpc-cv", budget=16, population=8, random_budget=0, out=tmp_path / "f", progress=False, driver=driver)
    assert s["driver"] == driver and s["cma"]["episodes"] == 16
    assert {"collisions_found", "cav_responsible_found"} <= set(s["cma"])
    assert set(s["worst"][0]["options"]["driver"]) == set(options["driver"])


def test_falsify_refuses_the_oracle_against_another_family(tmp_path):
    with pytest.raises(ValueError, match="reads the IRL driver"):
        falsify("mpc-oracle", budget=8, population=8, out=tmp_path / "f", progress=False, driver="idm")


def test_evaluate_ais_names_the_family_and_skips_the_floor(tmp_path):
    from evaluate.ais_eval import evaluate_ais

    generate(
        GenerationSpec("exploratory", 10, seed=9, chunk_size=10, config={"driver": "idm"}), tmp_path / "d", 1, False
    )
    r = evaluate_ais("exploratory", str(tmp_path / "d"), progress=False)
    assert r["driver_family"] == "idm" and "floor" not in r and "idm" in r["floor_skipped"]
    assert r["metrics"]["model"]["rmse"] > 0 and r["metrics"]["constant_velocity"]["rmse"] > 0


def test_driver_table(tmp_path):
    from evaluate.driver_table import driver_table

    path = tmp_path / "table.csv"
    path.write_text(
        "agent,rho,irl_safe_pct,irl_cav_responsible_pct,idm_safe_pct,idm_cav_responsible_pct\n"
        "mpc-cv,1.0,100.0,0.0,99.5,0.5\nmpc-oracle,1.0,100.0,0.0,,\n"
    )
    table = driver_table(path)
    assert "| `mpc-cv` ρ = 1.0 | 100.0 | 99.5 (0.5) |" in table and "| `mpc-oracle` ρ = 1.0 | 100.0 | - |" in table


def test_family_rows_table(tmp_path):
    from evaluate.driver_table import family_rows_table

    row = dict(episodes=200, safe=199, collision_pct=0.5, cav_responsible_pct=0.0, mean_travel_time=9.123)
    row |= dict(arrived_pct=100.0, decision_ms_median=1.234)
    rows = [
        {"driver": "sumo", "agent": "impc-ais-robust", "rho": 1.0, **row, "travel_vs_idm": 1.5, "paired_episodes": 43},
        {"driver": "irl", "agent": "idm", "rho": None, **row, "decision_ms_median": 0.0012},
    ]
    (tmp_path / "summary.json").write_text(json.dumps({"rows": rows}))
    table = family_rows_table(tmp_path / "summary.json")
    assert "| sumo | `impc-ais-robust` ρ = 1.0 | 199 of 200 | 0.5 | 0.0 | 9.12 | 100.0 | 1.50 (43) | 1.23 |" in table
    assert "| irl | `idm` | 199 of 200 | 0.5 | 0.0 | 9.12 | 100.0 | - | 0.001 |" in table
