"""Fitting the merge weights on data whose optimal weights are known."""

from __future__ import annotations

import csv
import json
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from groundstation.assembly import profile_copy
from groundstation.cli import main
from groundstation.estimation.fit import (
    FitInputError,
    PairedSamples,
    fit_weights,
    least_squares_weights,
    lms_weights,
    read_csv,
    read_estimates_jsonl,
    read_inputs,
)
from groundstation.frames import wrap_deg_array
from groundstation.profile import DEFAULT_PROFILE, load_profile, write_table

#: Noise std per axis (x, y, z, psi) of each marker. With independent noise the weight of the
#: large marker that minimises the merged error is s_small^2 / (s_large^2 + s_small^2).
SIGMA_LARGE = np.array([1.0, 0.8, 0.4, 2.0])
SIGMA_SMALL = np.array([0.5, 1.2, 0.9, 1.8])
KNOWN_W = SIGMA_SMALL**2 / (SIGMA_LARGE**2 + SIGMA_SMALL**2)


def synthetic(n: int = 3000, seed: int = 0, near_180: bool = False) -> PairedSamples:
    rng = np.random.default_rng(seed)
    truth = np.column_stack(
        [
            rng.uniform(-20, 20, n),
            rng.uniform(-20, 20, n),
            rng.uniform(5, 40, n),
            rng.uniform(170, 190, n) if near_180 else rng.uniform(-180, 180, n),
        ]
    )
    truth[:, 3] = wrap_deg_array(truth[:, 3])
    large = truth + rng.normal(size=(n, 4)) * SIGMA_LARGE
    small = truth + rng.normal(size=(n, 4)) * SIGMA_SMALL
    large[:, 3] = wrap_deg_array(large[:, 3])
    small[:, 3] = wrap_deg_array(small[:, 3])
    return PairedSamples(large, small, truth)


def test_least_squares_and_lms_recover_known_weights():
    s = synthetic()
    assert least_squares_weights(s) == pytest.approx(KNOWN_W, abs=0.03)
    assert lms_weights(s) == pytest.approx(KNOWN_W, abs=0.04)


def test_heading_pairs_across_180_fit_like_any_other():
    s = synthetic(near_180=True, seed=1)
    assert least_squares_weights(s)[3] == pytest.approx(KNOWN_W[3], abs=0.04)
    assert lms_weights(s)[3] == pytest.approx(KNOWN_W[3], abs=0.05)


def test_fitted_weights_beat_either_marker_alone():
    r = fit_weights(synthetic(seed=2))
    assert np.all(r.residual["lms"] < r.residual["large_only"])
    assert np.all(r.residual["lms"] < r.residual["small_only"])
    assert np.all(r.residual["least_squares"] <= r.residual["paper"] + 1e-9)
    assert r.residual["large_only"] == pytest.approx(SIGMA_LARGE, rel=0.08)
    assert "weight LMS" in r.table()


def test_too_few_samples_is_a_clear_error():
    s = synthetic(n=1)
    with pytest.raises(FitInputError, match="at least 2 frames"):
        fit_weights(s)


def write_csv(path: Path, s: PairedSamples, truth_prefix: str = "truth", gaps: bool = True) -> None:
    cols = ["t_s"] + [
        f"{p}_{a}"
        for p in ("large", "small", truth_prefix)
        for a in ("x_cm", "y_cm", "z_cm", "psi_deg")
    ]
    with path.open("w", newline="") as f:
        f.write("# paired raw marker errors and motion-capture truth\n")
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(len(s)):
            row = [i / 30.0, *s.large[i], *s.small[i], *s.truth[i]]
            w.writerow(row)
            if gaps and i % 10 == 0:  # a frame where the small marker was not seen
                w.writerow([i / 30.0 + 0.01, *s.large[i], "", "", "", "", *s.truth[i]])


def test_csv_reader_with_mocap_columns(tmp_path):
    s = synthetic(n=200, seed=3)
    p = tmp_path / "mocap.csv"
    write_csv(p, s, truth_prefix="mocap")
    got = read_csv(p)
    assert len(got) == 200  # the incomplete rows are skipped
    assert np.allclose(got.large, s.large) and np.allclose(got.truth, s.truth)


def test_csv_reader_names_missing_columns(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("t_s,large_x_cm\n0,1\n")
    with pytest.raises(FitInputError, match=r"bad.csv: missing CSV column\(s\) large_y_cm"):
        read_csv(p)


def test_csv_reader_names_a_bad_cell(tmp_path):
    s = synthetic(n=3, seed=4)
    p = tmp_path / "cell.csv"
    write_csv(p, s, gaps=False)
    text = p.read_text().splitlines()
    cells = text[3].split(",")
    cells[2] = "abc"
    text[3] = ",".join(cells)
    p.write_text("\n".join(text) + "\n")
    with pytest.raises(FitInputError, match="large_y_cm = 'abc'"):
        read_csv(p)


def write_run(run: Path, s: PairedSamples, wrapped: bool = False) -> None:
    """An ``estimates.jsonl`` as the logbook writes it: EstimateRecord fields per line."""
    run.mkdir(parents=True)
    keys = ("x_cm", "y_cm", "z_cm", "psi_deg")
    with (run / "estimates.jsonl").open("w") as f:
        for i in range(len(s)):
            rec = {
                "frame_index": i,
                "capture_time_s": i / 30.0,
                "stage": 2,
                "tracks": {
                    "large": {
                        "marker": "large",
                        "status": "measured",
                        "raw": dict(zip(keys, map(float, s.large[i]))),
                        "filtered": None,
                    },
                    "small": {
                        "marker": "small",
                        "status": "measured",
                        "raw": dict(zip(keys, map(float, s.small[i]))),
                        "filtered": None,
                    },
                },
                "merged": None,
                "truth": dict(zip(keys, map(float, s.truth[i]))),
            }
            if wrapped:
                rec = {"kind": "estimate", "t": i / 30.0, "data": rec}
            f.write(json.dumps(rec) + "\n")
            if i % 7 == 0:  # frames without truth or without the small marker are skipped
                rec2 = json.loads(json.dumps(rec))
                inner = rec2["data"] if wrapped else rec2
                inner["truth"] = None
                f.write(json.dumps(rec2) + "\n")
        f.write(json.dumps({"kind": "event", "text": "not an estimate"}) + "\n")
        f.write('{"frame_index": 99, "tracks": {"lar')  # torn last line of a crashed run


@pytest.mark.parametrize("wrapped", [False, True])
def test_jsonl_reader_is_tolerant(tmp_path, wrapped):
    s = synthetic(n=100, seed=5)
    write_run(tmp_path / "run1", s, wrapped=wrapped)
    got = read_estimates_jsonl(tmp_path / "run1" / "estimates.jsonl")
    assert len(got) == 100
    assert np.allclose(got.small, s.small)


def test_jsonl_reader_skips_hostile_lines(tmp_path):
    """A crafted estimates file: lines nested past the parser's recursion, NaN and huge
    numbers, wrong types in every slot. Each is skipped; the good lines still count."""
    s = synthetic(n=30, seed=6)
    write_run(tmp_path / "run", s)
    path = tmp_path / "run" / "estimates.jsonl"
    good = path.read_text().rsplit("\n", 1)[0] + "\n"  # without the torn last line
    pair = '{"tracks": {"large": {"raw": [LARGE, 0, 0, 0]}, "small": {"raw": [0, 0, 0, 0]}}, "truth": [0, 0, 0, 0]}'
    hostile = [
        "[" * 100_000 + "]" * 100_000,
        '{"tracks": ' + "{" * 50_000 + "}" * 50_000 + "}",
        pair.replace("LARGE", "NaN"),
        pair.replace("LARGE", "1e400"),
        '{"tracks": {"large": "raw", "small": 5}, "truth": {"x_cm": "a"}}',
        '{"tracks": [1, 2], "truth": [0, 0, 0, 0]}',
        '"just a string"',
    ]
    path.write_bytes((good + "\n".join(hostile) + "\n").encode() + b"\xff\xfe not UTF-8\n")
    got = read_estimates_jsonl(path)
    assert len(got) == 30
    assert np.allclose(got.large, s.large) and np.isfinite(got.truth).all()


def test_read_inputs_mixes_folders_and_csv(tmp_path):
    a, b = synthetic(n=50, seed=6), synthetic(n=70, seed=7)
    write_run(tmp_path / "logs" / "run-a", a)
    write_csv(tmp_path / "b.csv", b)
    samples, counts = read_inputs([tmp_path / "logs", tmp_path / "b.csv"])
    assert len(samples) == 120
    assert [n for _, n in counts] == [50, 70]
    with pytest.raises(FitInputError, match="no such file"):
        read_inputs([tmp_path / "missing.csv"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(FitInputError, match="no estimates.jsonl"):
        read_inputs([tmp_path / "empty"])


def test_cli_prints_without_writing_and_writes_when_asked(tmp_path, capsys):
    s = synthetic(n=1500, seed=8)
    write_csv(tmp_path / "data.csv", s)
    profile = tmp_path / "mine.toml"
    shutil.copy(DEFAULT_PROFILE, profile)
    # The profile's relative calibration path must still resolve; point it at the shipped one.
    text = profile.read_text().replace(
        'calibration = "calibration/', f'calibration = "{DEFAULT_PROFILE.parent}/calibration/'
    )
    profile.write_text(text)
    before = profile.read_text()

    assert main(["fit-weights", str(tmp_path / "data.csv"), "--out", str(profile)]) == 0
    out = capsys.readouterr().out
    assert "not written" in out and "small marker only" in out
    assert profile.read_text() == before

    figures = tmp_path / "fit.json"
    assert (
        main(
            [
                "fit-weights",
                str(tmp_path / "data.csv"),
                "--out",
                str(profile),
                "--write",
                "--json",
                str(figures),
            ]
        )
        == 0
    )
    loaded = load_profile(profile)
    w = loaded.estimation.weights
    assert [w.x, w.y, w.z, w.psi] == pytest.approx(KNOWN_W, abs=0.04)
    # Everything else in the profile survived the round trip, comments included.
    original = tomllib.loads(before)
    now = tomllib.loads(profile.read_text())
    comments = [ln for ln in before.splitlines() if ln.lstrip().startswith("#")]
    assert comments and all(c in profile.read_text().splitlines() for c in comments)
    assert now["target"] == original["target"]
    assert now["camera"] == original["camera"]
    assert now["estimation"]["n_max"] == original["estimation"]["n_max"]
    data = json.loads(figures.read_text())
    assert data["samples"] == 1500
    assert data["weights"]["least_squares"]["z"] == pytest.approx(KNOWN_W[2], abs=0.03)


def test_cli_creates_a_new_profile_that_loads(tmp_path):
    s = synthetic(n=300, seed=9)
    write_csv(tmp_path / "data.csv", s)
    out = tmp_path / "profiles" / "fitted.toml"
    assert main(["fit-weights", str(tmp_path / "data.csv"), "--out", str(out), "--write"]) == 0
    loaded = load_profile(out)
    assert loaded.name == "fitted"
    assert loaded.estimation.weights.z == pytest.approx(KNOWN_W[2], abs=0.06)


def test_cli_reports_bad_input(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("t_s\n0\n")
    assert main(["fit-weights", str(p), "--out", str(tmp_path / "x.toml")]) == 1
    assert "missing CSV column" in capsys.readouterr().err


def test_fit_from_a_run_written_by_the_logbook(tmp_path):
    """Estimator records -> the logbook's RunWriter -> fit-weights reading the run folder."""
    from groundstation import records
    from groundstation.estimation.estimator import Estimator
    from groundstation.frames import PoseError
    from groundstation.logbook.writer import RunWriter

    s = synthetic(n=400, seed=10)
    profile = load_profile()
    est = Estimator(profile.estimation)
    writer = RunWriter(
        tmp_path / "logs",
        profile_copy(profile),
        meta={"simulated": True},
        record_frames=False,
        record_video=False,
        run_name="fit-run",
    )
    writer.open()
    try:
        for i in range(len(s)):
            t = i / 30.0
            ms = tuple(
                records.MarkerMeasurement(
                    marker=name,
                    dictionary="d",
                    id=0,
                    corners_px=np.zeros((4, 2)),
                    rvec=np.zeros(3),
                    tvec_m=np.zeros(3),
                    reprojection_error_px=0.1,
                    error=PoseError.from_array(arr[i]),
                    vision_tilt_deg=0.0,
                    capture_time_s=t,
                )
                for name, arr in (("large", s.large), ("small", s.small))
            )
            det = records.FrameDetections(i, t, ms, truth=PoseError.from_array(s.truth[i]))
            writer.write(est.update(det))
    finally:
        writer.close()
    samples, counts = read_inputs([tmp_path / "logs"])
    assert counts[0][0].name == "fit-run"
    assert len(samples) == 400
    assert np.allclose(samples.large, s.large)
    assert least_squares_weights(samples) == pytest.approx(KNOWN_W, abs=0.06)


def test_write_appends_a_weights_table_and_falls_back_on_inline_tables(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('# mine\nname = "p"\n\n[estimation]\nn_max = 5\n')
    write_table(p, "estimation.weights", {"x": 0.1, "y": 0.2, "z": 0.3, "psi": 0.4})
    assert p.read_text().startswith("# mine\n")
    loaded = load_profile(p)
    assert loaded.estimation.n_max == 5 and loaded.estimation.weights.psi == 0.4
    p.write_text('name = "p"\nestimation = { n_max = 6, weights = { x = 0.9 } }\n')
    write_table(p, "estimation.weights", {"x": 0.1, "y": 0.2, "z": 0.3, "psi": 0.4})
    loaded = load_profile(p)
    assert loaded.estimation.n_max == 6 and loaded.estimation.weights.x == 0.1


def test_an_unusable_result_leaves_the_file_alone(tmp_path):
    from groundstation.profile import ProfileError

    p = tmp_path / "p.toml"
    original = 'name = "p"\n[estimation]\nbogus_key = 1\n'
    p.write_text(original)
    with pytest.raises(ProfileError, match="bogus_key"):
        write_table(p, "estimation.weights", {"x": 0.1, "y": 0.2, "z": 0.3, "psi": 0.4})
    assert p.read_text() == original
    assert [f.name for f in tmp_path.iterdir()] == ["p.toml"]
