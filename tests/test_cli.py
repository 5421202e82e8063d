"""The merge-ramp command line."""

import json

from evaluate.cli import main


def test_simulate_writes_metrics_and_figure(tmp_path, capsys):
    fig, out = tmp_path / "sim.png", tmp_path / "sim.json"
    rc = main(["simulate", "--driver", "aggressive", "--state", "0", "12", "0", "12",
               "--agent", "constant-speed", "--figure", str(fig), "--json", str(out)])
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
