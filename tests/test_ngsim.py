"""NGSIM I-80: the two file forms, cleaning, merger extraction, the validation pipeline, the fixture."""

import json
from pathlib import Path

import numpy as np
import pytest

from evaluate.cli import main
from train.ngsim.fixture import FIXTURE_DIR, fixture_files, generate_fixture
from train.ngsim.format import NGSIMFormatError, format_csv, format_raw, read_csv, read_ngsim, read_raw
from train.ngsim.mergers import find_mergers
from train.ngsim.tracks import FOOT, central_difference, load_tracks, smooth

MANIFEST = json.loads((FIXTURE_DIR / "fixture.json").read_text())


def _row(vid, frame, y_ft, lane=6, v_fts=30.0, t0=1113433135300, x_ft=66.0):
    return [
        vid,
        frame,
        50,
        t0 + (frame - 1) * 100,
        x_ft,
        y_ft,
        0.0,
        0.0,
        15.0,
        6.0,
        2,
        v_fts,
        0.0,
        lane,
        0,
        0,
        0.0,
        0.0,
    ]


def _expected():
    return {(m["ramp_id"], m["lead_id"], m["lag_id"], m["merge_time_ms"]) for m in MANIFEST["mergers"]}


def test_raw_round_trip_is_exact():
    path = Path(fixture_files("raw")[0])
    table = read_raw(path)
    assert table.values.shape[1] == 18
    assert format_raw(table.values) == path.read_text()


def test_csv_holds_the_raw_rows_and_only_the_chosen_location(tmp_path):
    raw = np.concatenate([read_raw(p).values for p in fixture_files("raw")])
    csv = read_csv(fixture_files("csv")[0])
    assert len(csv.values) == len(raw) + 3  # three duplicated rows
    assert {tuple(r) for r in csv.values} == {tuple(r) for r in raw}
    everything = read_csv(fixture_files("csv")[0], location=None)
    assert len(everything.group_names) == 2 and len(everything.values) == len(csv.values) + 30
    # and a CSV written from rows reads back to the same rows
    path = tmp_path / "small.csv"
    path.write_text(format_csv(raw[:50], ["i-80"] * 50))
    np.testing.assert_array_equal(read_ngsim(path).values, raw[:50])


def test_units_are_converted_and_smoothing_keeps_a_straight_line(tmp_path):
    path = tmp_path / "line.txt"
    path.write_text(format_raw(np.array([_row(1, f, 100.0 + 3.0 * f) for f in range(1, 41)])))  # 30 ft/s
    tracks = load_tracks([path])
    np.testing.assert_allclose(tracks.y, (100.0 + 3.0 * np.arange(1, 41)) * FOOT, atol=1e-9)
    np.testing.assert_allclose(tracks.x, 66.0 * FOOT)
    np.testing.assert_allclose(tracks.v, 30.0 * FOOT, atol=1e-9)
    np.testing.assert_allclose(tracks.a, 0.0, atol=1e-9)
    np.testing.assert_allclose(tracks.v_recorded, 30.0 * FOOT)


def test_smoothing_reduces_noise_within_tracks_only():
    rng = np.random.default_rng(0)
    track = np.repeat([0, 1], 200)
    truth = np.concatenate([np.linspace(0, 50, 200), np.linspace(500, 520, 200)])
    noisy = truth + rng.normal(0, 0.3, 400)
    smoothed = smooth(noisy, track, width=5.0)
    assert np.std(smoothed - truth) < 0.5 * np.std(noisy - truth)
    assert abs(smoothed[200] - truth[200]) < 1.0  # no leak from track 0 into track 1
    np.testing.assert_allclose(
        central_difference(truth, track, 0.1)[[0, 150, 399]], [2.5126, 2.5126, 1.0050], atol=1e-3
    )


def test_vehicle_ids_repeated_across_periods_are_separate_tracks_and_duplicates_dropped(tmp_path):
    first = [_row(7, f, 10.0 + 3.0 * f) for f in range(1, 31)]
    second = [_row(7, f, 10.0 + 3.0 * f, t0=1113436735300) for f in range(1, 31)]
    rows = np.array(first + second + first[:2])
    path = tmp_path / "two_periods.csv"
    path.write_text(format_csv(rows, ["i-80"] * len(rows)))
    tracks = load_tracks([path])
    assert len(tracks) == 2 and list(tracks.vehicle_id) == [7, 7]
    assert tracks.report["duplicates_dropped"] == 2
    assert [tracks.stop[k] - tracks.start[k] for k in range(2)] == [30, 30]


def test_a_short_gap_is_filled_and_a_long_one_splits(tmp_path):
    rows = [_row(3, f, 3.0 * f) for f in list(range(1, 11)) + list(range(13, 21)) + list(range(40, 50))]
    path = tmp_path / "gaps.txt"
    path.write_text(format_raw(np.array(rows)))
    tracks = load_tracks([path])
    assert len(tracks) == 2 and tracks.report["frames_filled"] == 2
    assert np.all(np.diff(tracks.time_ms[tracks.rows(0)]) == 100)


@pytest.mark.parametrize(
    "line, message",
    [
        ("1 2 3\n", "expected 18 columns, found 3"),
        (" ".join(["1"] * 11 + ["fast"] + ["1"] * 6) + "\n", "v_Vel is not a number: 'fast'"),
        (" ".join(["1"] * 13 + ["6.5"] + ["1"] * 4) + "\n", "must be positive integers"),
        (" ".join(["1"] * 5 + ["nan"] + ["1"] * 12) + "\n", "not finite"),
    ],
)
def test_a_malformed_raw_row_names_file_and_line(tmp_path, line, message):
    path = tmp_path / "bad.txt"
    good = format_raw(np.array([_row(1, 1, 0.0), _row(1, 2, 3.0)]))
    path.write_text(good + "\n" + line)
    with pytest.raises(NGSIMFormatError, match=rf"bad.txt:4: .*{message}"):
        read_ngsim(path)


def test_a_malformed_csv_names_file_and_line(tmp_path):
    text = format_csv(np.array([_row(1, 1, 0.0), _row(1, 2, 3.0)]), ["i-80"] * 2)
    path = tmp_path / "bad.csv"
    path.write_text(text + "1,2,3\n")
    with pytest.raises(NGSIMFormatError, match=r"bad.csv:4: expected 25 fields, found 3"):
        read_ngsim(path)
    path.write_text(text.replace("Lane_ID,", "Lane,", 1))
    with pytest.raises(NGSIMFormatError, match=r"bad.csv:1: .*missing columns \['Lane_ID'\]"):
        read_ngsim(path)


@pytest.mark.parametrize("form", ["raw", "csv"])
def test_extraction_finds_exactly_the_fixture_mergers(form):
    counts = {}
    mergers = find_mergers(load_tracks(fixture_files(form)), counts=counts)
    assert counts == {"candidates": 16, "without_neighbours": 0, "too_short": 0}
    assert {(m.ramp_id, m.lead_id, m.lag_id, m.merge_time_ms) for m in mergers} == _expected()
    for m in mergers:
        assert m.inputs.shape == (len(m.time_ms), 9) and np.isfinite(m.inputs).all()
        assert np.all(np.diff(m.time_ms) == 100)
        at = np.searchsorted(m.time_ms, m.merge_time_ms)
        assert m.inputs[at, 3] > m.inputs[at, 0] >= m.inputs[at, 6]  # lead ahead, lag behind


def test_the_shipped_fixture_is_what_its_script_writes(tmp_path):
    generate_fixture(tmp_path)
    for name in [*(Path(p).name for p in fixture_files("raw")), "ngsim-fixture.csv", "fixture.json"]:
        assert (tmp_path / name).read_bytes() == (FIXTURE_DIR / name).read_bytes(), name


def test_the_pipeline_trains_and_reports_finite_rmses(tmp_path):
    out, summary_path = tmp_path / "ngsim", tmp_path / "ngsim.json"
    assert (
        main(
            [
                "ngsim",
                "--data",
                fixture_files("csv")[0],
                "--out",
                str(out),
                "--json",
                str(summary_path),
                "--epochs",
                "4",
            ]
        )
        == 0
    )
    summary = json.loads(summary_path.read_text())
    assert summary["mergers"] == len(MANIFEST["mergers"])
    assert summary["split"] == {"train": 11, "validation": 2, "test": 3}
    values = [summary["test"]["rmse_lateral"], summary["test"]["rmse_longitudinal"]]
    values += [v[k] for v in summary["test"]["vehicles"] for k in ("rmse_lateral", "rmse_longitudinal")]
    assert len(values) == 8 and all(np.isfinite(values))
    for name in ("model.pt", "mergers.csv", "ngsim_predictions.png", "summary.json"):
        assert (out / name).stat().st_size > 0
    from agents.ais_model import load_checkpoint

    model, meta = load_checkpoint(out / "model.pt")
    assert meta["preset"] == "ngsim" and model.config.state_dim == 24 and model.config.outputs == 2


def test_a_merger_without_a_lead_is_counted_not_extracted(tmp_path):
    ramp = [_row(1, f, 100.0 + 3.0 * f, lane=7 if f < 15 else 6) for f in range(1, 31)]
    lag = [_row(2, f, 60.0 + 3.0 * f) for f in range(1, 31)]
    path = tmp_path / "alone.txt"
    path.write_text(format_raw(np.array(ramp + lag)))
    counts = {}
    assert find_mergers(load_tracks([path]), counts=counts) == []
    assert counts == {"candidates": 1, "without_neighbours": 1, "too_short": 0}


def test_a_location_with_no_rows_is_a_clear_error():
    with pytest.raises(ValueError, match="no NGSIM rows"):
        load_tracks(fixture_files("csv"), location="lankershim")


def test_too_few_mergers_is_a_clear_error(tmp_path):
    path = tmp_path / "none.txt"
    path.write_text(format_raw(np.array([_row(1, f, 3.0 * f) for f in range(1, 30)])))
    assert main(["ngsim", "--data", str(path), "--out", str(tmp_path / "o"), "--epochs", "1"]) == 2
