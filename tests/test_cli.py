"""The merge-ramp command line."""

import json
import platform

import pytest

from evaluate.cli import main
from train.jobs import allocator


def test_simulate_writes_metrics_and_figure(tmp_path, capsys):
    fig, out = tmp_path / "sim.png", tmp_path / "sim.json"
    rc = main(
        [
            "simulate",
            "--driver",
            "aggressive",
            "--state",
            "0",
            "12",
            "0",
            "12",
            "--agent",
            "constant-speed",
            "--figure",
            str(fig),
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    data = json.loads(out.read_text())
    assert data["metrics"]["order"] == "hdv_first"
    assert data["metrics"]["unsafe"] is False
    assert fig.stat().st_size > 10_000
    assert "min_conflict_distance" in capsys.readouterr().out


def test_simulate_default_seeded_run(tmp_path):
    out = tmp_path / "a.json"
    assert main(["simulate", "--figure", str(tmp_path / "a.png"), "--json", str(out)]) == 0
    first = json.loads(out.read_text())
    assert main(["simulate", "--figure", str(tmp_path / "b.png"), "--json", str(out)]) == 0
    assert json.loads(out.read_text()) == first


def test_simulate_bad_weights_is_a_clear_error(tmp_path, capsys):
    rc = main(["simulate", "--weights", "1", "-1", "12", "--figure", str(tmp_path / "x.png")])
    assert rc == 2
    assert "w2" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_simulate_mpc_options_and_the_longer_horizon_near_miss(tmp_path, capsys):
    # Seed 951: a conservative HDV stops short of the conflict point; at H = 10 the oracle MPC
    # has to cross within r_safe of it, at H = 20 it holds back and the HDV goes first.
    unsafe = {}
    for horizon in ("10", "20"):
        out = tmp_path / f"h{horizon}.json"
        assert (
            main(
                [
                    "simulate",
                    "--agent",
                    "mpc-oracle",
                    "--seed",
                    "951",
                    "--horizon",
                    horizon,
                    "--figure",
                    str(tmp_path / f"h{horizon}.png"),
                    "--json",
                    str(out),
                ]
            )
            == 0
        )
        unsafe[horizon] = json.loads(out.read_text())["metrics"]["unsafe"]
    assert unsafe == {"10": True, "20": False}
    assert main(["simulate", "--agent", "idm", "--rho", "0.6", "--figure", str(tmp_path / "x.png")]) == 2
    assert "only for the MPC agents" in capsys.readouterr().err
    assert main(["simulate", "--agent", "mpc-cv", "--model", "safe", "--figure", str(tmp_path / "x.png")]) == 2
    assert "--model is for the AIS agents" in capsys.readouterr().err


def test_generate_train_and_evaluate_ais(tmp_path, capsys):
    data, ckpt = tmp_path / "data", tmp_path / "m.pt"
    assert (
        main(
            [
                "generate",
                "--strategy",
                "exploratory",
                "--episodes",
                "20",
                "--chunk-size",
                "10",
                "--out",
                str(data),
                "--v-ref",
                "11",
                "15",
                "--z2",
                "0",
                "10",
                "--json",
                str(tmp_path / "g.json"),
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "g.json").read_text())
    assert summary["episodes"] == 20 and 0 <= summary["unsafe_pct"] <= 100
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["env_config"]["driver_distribution"]["v_ref"] == [11.0, 15.0]
    assert main(["train-ais", "--dataset", str(data), "--preset", "paper", "--epochs", "3", "--out", str(ckpt)]) == 0
    out = tmp_path / "e.json"
    assert (
        main(
            [
                "evaluate-ais",
                "--model",
                str(ckpt),
                "--dataset",
                str(data),
                "--figure",
                str(tmp_path / "f.png"),
                "--json",
                str(out),
                "--floor-samples",
                "4",
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["split"] == "test" and len(result["rmse_per_step"]) == 10 and result["rmse"] > 0
    assert result["rmse_after_first_step"] > 0 and result["rmse_floor"] > 0
    assert len(result["rmse_per_time"]) > 10 and all(x >= 0 for x in result["rmse_per_time"])
    assert len(result["first_step_spread_per_step"]) == 10
    assert (tmp_path / "f.png").stat().st_size > 10_000
    assert main(["evaluate-ais", "--model", "nonexistent", "--dataset", str(data)]) == 2
    assert "unknown AIS model" in capsys.readouterr().err


def test_the_long_jobs_allocator_settings_take_on_glibc():
    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert allocator.keep_freed_memory()
