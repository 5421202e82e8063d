"""The merge-ramp command line."""

import json
import os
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
                "--particles",
                "32",
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["split"] == "test" and len(result["rmse_per_step"]) == 10 and result["rmse"] > 0
    assert result["rmse_after_first_step"] > 0 and result["floor"]["overall"]["floor"] > 0
    assert len(result["rmse_per_time"]) > 10 and all(x >= 0 for x in result["rmse_per_time"])
    assert len(result["floor"]["per_horizon_step"]["floor"]) == 10
    assert set(result["metrics"]) == {"model", "constant_velocity", "floor"}
    assert (tmp_path / "f.png").stat().st_size > 10_000 and (tmp_path / "f_by_step.png").stat().st_size > 10_000
    assert main(["evaluate-ais", "--model", "nonexistent", "--dataset", str(data)]) == 2
    assert "unknown AIS model" in capsys.readouterr().err


def test_the_long_jobs_allocator_settings_take_on_glibc():
    if platform.libc_ver()[0] != "glibc":
        pytest.skip("mallopt is glibc's")
    assert allocator.keep_freed_memory()


def _one_line_error(capsys, argv, expected):
    """``main(argv)`` fails with exit 2 and one line on stderr that contains ``expected``."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:
        raise SystemExit(main(argv))
    err = capsys.readouterr().err.strip().splitlines()
    err = [line for line in err if "it/s]" not in line and "%|" not in line]  # progress bars
    assert exit_info.value.code == 2 and len(err) == 1 and expected in err[0], err
    assert "Traceback" not in err[0]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["benchmark", "--episodes", "0"], "--episodes: must be an integer in [1, 100000], got 0"),
        (["benchmark", "--episodes", "-5"], "--episodes: must be an integer in [1, 100000], got -5"),
        (["benchmark", "--workers", "0"], "--workers: must be an integer in [1, 1024], got 0"),
        (["benchmark", "--rho", "9"], "--rho: must be in [0, 5] s, got 9"),
        (["benchmark", "--rho", "nan"], "--rho: must be finite"),
        (["benchmark", "--ray-address", "auto"], "--ray-address is for --backend ray"),
        (["benchmark", "--agents", "nobody"], "invalid choice: 'nobody'"),
        (["train-ais", "--dataset", "x", "--out", "m.pt", "--epochs", "0"], "--epochs: must be an integer in [1,"),
        (["generate", "--strategy", "safe", "--out", "d", "--workers", "0"], "--workers: must be an integer in [1,"),
        # outputs and formats checked before any work
        (["train-ais", "--dataset", "x", "--out", "/proc/x/m.pt"], "--out /proc/x/m.pt: cannot write in /proc"),
        (["benchmark", "--json", "/proc/x/a.json"], "--json /proc/x/a.json: cannot write in /proc"),
        (["simulate", "--figure", "a.xyz"], "--figure a.xyz: no figure format '.xyz'"),
        # options that do not apply to what was asked
        (["closed-loop", "--agents", "idm", "--horizon", "5"], "--horizon: only for the MPC agents"),
        (["closed-loop", "--agents", "idm", "--solver", "ipopt"], "--solver: only for the MPC agents"),
        (["benchmark", "--agents", "idm", "--check-ipopt", "2"], "--check-ipopt reruns an MPC row"),
        (["generate", "--strategy", "exploratory", "--rho", "0.5", "--out", "d"], "--rho is the safe strategy's"),
        (["ngsim", "--location", "nosuch"], "--location: invalid choice: 'nosuch'"),
        (["simulate", "--model", ""], "--model: must not be empty"),
        (["simulate", "--seed", "x"], "--seed: must be an integer, got 'x'"),
    ],
)
def test_every_bad_argument_is_one_line(tmp_path, monkeypatch, capsys, argv, expected):
    monkeypatch.chdir(tmp_path)
    _one_line_error(capsys, argv, expected)
    assert not any(tmp_path.iterdir()), "nothing is written for a refused command"


def test_a_bad_dataset_is_one_line(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("# not a dataset\n")
    _one_line_error(
        capsys,
        ["evaluate-ais", "--model", "safe", "--dataset", str(readme), "--out", str(tmp_path / "e")],
        "README.md: not a merge-ramp dataset",
    )
    data = tmp_path / "data"
    assert main(["generate", "--strategy", "exploratory", "--episodes", "10", "--out", str(data)]) == 0
    manifest = json.loads((data / "manifest.json").read_text())
    del manifest["num_chunks"]
    (data / "manifest.json").write_text(json.dumps(manifest))
    _one_line_error(
        capsys,
        ["train-ais", "--dataset", str(data), "--out", str(tmp_path / "m.pt")],
        "manifest lacks or mistypes ['num_chunks']",
    )


def test_a_truncated_benchmark_chunk_is_one_line_naming_it(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["benchmark", "--agents", "idm", "--episodes", "5", "--out", str(out)]) == 0
    chunk = next((out / "chunks").glob("*.json"))
    chunk.write_text(chunk.read_text()[:40])
    _one_line_error(
        capsys,
        ["benchmark", "--agents", "idm", "--episodes", "5", "--out", str(out)],
        f"{chunk.name}: corrupt benchmark chunk",
    )


def test_outputs_are_checked_before_any_work(tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("mine")
    locked = tmp_path / "readonly"
    locked.mkdir()
    locked.chmod(0o500)
    dataset = tmp_path / "data"
    assert main(["generate", "--strategy", "exploratory", "--episodes", "10", "--out", str(dataset)]) == 0
    cases = [
        (["train-ais", "--dataset", str(dataset), "--out", str(a_file)], "exists and is not an AIS checkpoint"),
        (["train-ais", "--dataset", str(dataset), "--out", str(tmp_path)], "is a directory"),
        (["ngsim", "--out", str(a_file)], "is an existing file"),
        (["ngsim", "--out", str(dataset)], "holds the output of `merge-ramp generate`"),
        (["benchmark", "--agents", "idm", "--out", str(dataset)], "holds the output of `merge-ramp generate`"),
        (["train-sb3", "--algo", "ppo", "--out", str(a_file)], "is an existing file"),
        (["simulate", "--out", str(a_file)], "is a file, not a directory"),
    ]
    if os.geteuid() != 0:  # root writes anywhere
        cases += [
            (["benchmark", "--agents", "idm", "--out", str(locked)], "is not writable"),
            (["ngsim", "--out", str(locked / "sub")], "is not writable"),
        ]
    for argv, expected in cases:
        _one_line_error(capsys, argv, expected)
    assert a_file.read_text() == "mine"
    locked.chmod(0o700)


def test_simulate_writes_an_animation_of_one_frame_a_step(tmp_path, capsys):
    from PIL import Image

    video, record = tmp_path / "episode.gif", tmp_path / "episode.json"
    argv = ["simulate", "--agent", "idm", "--seed", "3", "--out", str(tmp_path), "--video", str(video)]
    assert main([*argv, "--json", str(record)]) == 0
    steps = json.loads(record.read_text())["steps"]
    with Image.open(video) as gif:
        assert gif.format == "GIF" and gif.n_frames == steps + 1  # the reset's frame, then one a step
        assert gif.size == (720, 300)
    _one_line_error(capsys, [*argv[:-1], str(tmp_path / "episode.mp4")], "the animation is a GIF")


def test_every_option_has_help_without_doubled_words_and_every_command_takes_json():
    import re

    from evaluate.cli import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if a.dest == "command").choices
    for name, command in commands.items():
        options = {o for a in command._actions for o in a.option_strings}
        assert "--json" in options, name
        for action in command._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"{name} {action.option_strings} has no help"
                assert not re.search(r"'s the\b", action.help), f"{name} {action.option_strings}: {action.help}"
    assert "``" not in (parser.description or "")


def test_an_unknown_option_points_to_its_commands_help(capsys):
    _one_line_error(
        capsys, ["benchmark", "--nosuch"], "unrecognized arguments: --nosuch (see merge-ramp benchmark --help)"
    )
