"""Log readers against hostile run folders (issue 12, items 8 and 9).

A run folder is outside input: copied around, edited, or crafted. Every reader (``logs
list/show``, ``plot``, ``export``, ``replay``) must (1) never open a file outside the run folder,
whatever meta.json, frames.jsonl or a symlink says, (2) skip and count a record of the wrong
shape like a truncated one instead of crashing, and (3) ``replay --check`` must fail when frames
the log names could not be replayed. Each rule is checked with several hostile inputs.
"""

from __future__ import annotations

import base64
import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from groundstation.assembly import profile_copy
from groundstation.cli import main
from groundstation.logbook import layout
from groundstation.logbook.reader import list_runs, open_run
from groundstation.logbook.synthetic import synthetic_run
from groundstation.logbook.writer import RunWriter
from groundstation.profile import load_profile

SECRET = b"TOP-SECRET-not-part-of-any-run-8c1f2d"


def _write(directory: Path, name: str) -> Path:
    profile = load_profile()
    profile.logbook.frame_queue_max_frames = 100_000
    profile.logbook.keep_empty_frames_every = 1
    profile.logbook.keep_detected_frames_every = 1
    writer = RunWriter(
        directory,
        profile_copy(profile),
        meta={"simulated": True, "uri": "sim://", "seed": 3},
        record_frames=True,
        run_name=name,
    )
    writer.open()
    for r in synthetic_run(duration_s=3.0, with_frames=True, image_shape=(60, 80, 3)):
        writer.write(r)
    writer.close({"outcome": "perched", "duration_s": 3.0})
    assert writer.path is not None
    return writer.path


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("pristine"), "2026-01-01_120000_run")


@pytest.fixture
def run(pristine, tmp_path) -> Path:
    """A fresh copy of a good run, in ``tmp_path/logs``, with a secret file next to the logs."""
    (tmp_path / "secret.yaml").write_bytes(SECRET)
    (tmp_path / "secret.png").write_bytes(SECRET)
    return Path(shutil.copytree(pristine, tmp_path / "logs" / pristine.name, symlinks=True))


def _lines(path: Path) -> list[str]:
    return path.read_text(encoding="utf-8").splitlines(keepends=True)


def _insert_line(run: Path, stream: str, text: str, at: int = 1) -> None:
    """Put a hostile line in the middle of a stream (not last: that would be 'truncated')."""
    path = run / layout.stream_file(stream)
    lines = _lines(path)
    lines.insert(at, text + "\n")
    path.write_text("".join(lines), encoding="utf-8")


def _edit_meta(run: Path, **changes: object) -> None:
    meta = json.loads((run / layout.META_FILE).read_text())
    meta.update(changes)
    (run / layout.META_FILE).write_text(json.dumps(meta))


def _edit_frame_line(run: Path, n: int, **changes: object) -> None:
    path = run / layout.FRAMES_INDEX
    lines = _lines(path)
    entry = json.loads(lines[n])
    entry.update(changes)
    lines[n] = json.dumps(entry) + "\n"
    path.write_text("".join(lines), encoding="utf-8")


def _no_secret_in(path: Path) -> None:
    data = path.read_bytes()
    assert SECRET not in data
    assert base64.b64encode(SECRET) not in data


# ---- rule 1: containment -----------------------------------------------------------------


def _calibration_absolute(run: Path) -> str:
    _edit_meta(run, calibration_file=str(run.parents[1] / "secret.yaml"))
    return "calibration_file"


def _calibration_dotdot(run: Path) -> str:
    _edit_meta(run, calibration_file="../../secret.yaml")
    return "calibration_file"


def _calibration_symlink(run: Path) -> str:
    (run / "calibration.yaml").unlink()
    (run / "calibration.yaml").symlink_to(run.parents[1] / "secret.yaml")
    return "calibration_file"


def _frame_absolute(run: Path) -> str:
    _edit_frame_line(run, 2, file=str(run.parents[1] / "secret.png"))
    return "file"


def _frame_dotdot(run: Path) -> str:
    _edit_frame_line(run, 2, file="../../secret.png")
    return "file"


def _frame_symlink(run: Path) -> str:
    name = json.loads(_lines(run / layout.FRAMES_INDEX)[2])["file"]
    (run / name).unlink()
    (run / name).symlink_to(run.parents[1] / "secret.png")
    return "file"


def _frames_dir_symlink(run: Path) -> str:
    outside = run.parents[1] / "elsewhere"
    shutil.move(run / layout.FRAMES_DIR, outside)
    name = json.loads(_lines(run / layout.FRAMES_INDEX)[2])["file"]
    (outside / Path(name).name).write_bytes(SECRET)
    (run / layout.FRAMES_DIR).symlink_to(outside, target_is_directory=True)
    return "file"


def _profile_symlink(run: Path) -> str:
    (run / layout.PROFILE_FILE).unlink()
    (run / layout.PROFILE_FILE).symlink_to(run.parents[1] / "secret.yaml")
    return layout.PROFILE_FILE


ESCAPES: dict[str, Callable[[Path], str]] = {
    "calibration_file absolute": _calibration_absolute,
    "calibration_file ../..": _calibration_dotdot,
    "calibration.yaml symlink": _calibration_symlink,
    "frame file absolute": _frame_absolute,
    "frame file ../..": _frame_dotdot,
    "frame png symlink": _frame_symlink,
    "frames/ folder symlink": _frames_dir_symlink,
    "profile.toml symlink": _profile_symlink,
}


@pytest.mark.parametrize("escape", list(ESCAPES), ids=list(ESCAPES))
def test_export_never_embeds_a_file_outside_the_run_folder(run, tmp_path, capsys, escape):
    key = ESCAPES[escape](run)
    out = tmp_path / "out.mcap"
    assert main(["export", str(run), "--mcap", str(out)]) == 0
    _no_secret_in(out)
    err = capsys.readouterr().err
    if key != layout.PROFILE_FILE:  # a refused profile copy is the profile loader's message
        assert "outside the run folder" in err and key in err, err
    log = open_run(run)
    list(log.frame_files())
    log.attachment("calibration_file")
    assert any("outside the run folder" in p.reason for p in log.problems) or key == (
        layout.PROFILE_FILE
    )


@pytest.mark.parametrize("escape", list(ESCAPES), ids=list(ESCAPES))
def test_no_reader_opens_a_file_outside_the_run_folder(run, tmp_path, escape, monkeypatch):
    """show, plot, replay and the mp4 export never read the secret (open() is watched)."""
    ESCAPES[escape](run)
    secret = {(run.parents[1] / "secret.yaml").resolve(), (run.parents[1] / "secret.png").resolve()}
    if escape == "frames/ folder symlink":
        secret |= {p.resolve() for p in (run.parents[1] / "elsewhere").iterdir()}
    opened: list[Path] = []
    import builtins
    import io

    import cv2

    real_open, real_io_open, real_imread = builtins.open, io.open, cv2.imread

    def watch(file, *args, **kwargs):
        if isinstance(file, (str, Path)):
            opened.append(Path(file).resolve())
        return real_open(file, *args, **kwargs)

    def watch_imread(file, *args, **kwargs):
        opened.append(Path(file).resolve())
        return real_imread(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", watch)
    monkeypatch.setattr(io, "open", watch)
    monkeypatch.setattr(cv2, "imread", watch_imread)
    main(["logs", "show", str(run)])
    main(["plot", str(run), "--out", str(tmp_path / "plots")])
    main(["export", str(run), "--mp4", str(tmp_path / "out.mp4")])
    log = open_run(run)
    frames = list(log.frames())
    assert len(frames) == log.count("frames") - log.frames_refused
    monkeypatch.setattr(builtins, "open", real_open)
    monkeypatch.setattr(io, "open", real_io_open)
    assert not (set(opened) & secret), sorted(set(opened) & secret)


@pytest.mark.parametrize(
    "where",
    ["missing/dir/f.mcap", "no_such/f.mcap", "a_file.txt/f.mcap", "a_folder"],
)
def test_export_to_an_unusable_path_is_one_clear_line_and_creates_nothing(
    run, tmp_path, capsys, where
):
    (tmp_path / "a_file.txt").write_text("x")
    (tmp_path / "a_folder").mkdir()
    before = sorted(p for p in tmp_path.rglob("*") if "logs" not in p.parts)
    target = tmp_path / where
    assert main(["export", str(run), "--mcap", str(target)]) == 2
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and str(target) in lines[0], captured.err
    assert "Traceback" not in captured.err
    assert sorted(p for p in tmp_path.rglob("*") if "logs" not in p.parts) == before


# ---- rule 2: records of the wrong shape --------------------------------------------------


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


HOSTILE_LINES: dict[str, tuple[str, str]] = {
    "1e400 frame index": (
        "estimates",
        (
            '{"type":"EstimateRecord","frame_index":1e400,"capture_time_s":1000.1,"stage":null,'
            '"tracks":{},"merged":null}'
        ),
    ),
    "huge integer frame index": (
        "estimates",
        '{"type":"EstimateRecord","frame_index":' + "9" * 30 + ',"capture_time_s":1000.1,'
        '"stage":null,"tracks":{},"merged":null}',
    ),
    "1e400 position": (
        "telemetry",
        (
            '{"type":"DroneState","time_s":1000.2,"x_m":1e400,"y_m":0,"z_m":0,"vx_mps":0,'
            '"vy_mps":0,"vz_mps":0,"roll_deg":0,"pitch_deg":0,"yaw_deg":0}'
        ),
    ),
    "string for a number": (
        "telemetry",
        (
            '{"type":"DroneState","time_s":"1000.2","x_m":"0.1","y_m":0,"z_m":0,"vx_mps":0,'
            '"vy_mps":0,"vz_mps":0,"roll_deg":0,"pitch_deg":0,"yaw_deg":0}'
        ),
    ),
    "NaN time": (
        "phases",
        (
            '{"type":"PhaseChange","time_s":NaN,"phase":"search","previous":null,"reason":"x",'
            '"attempt":1}'
        ),
    ),
    "inf time": (
        "events",
        '{"type":"Event","time_s":Infinity,"level":"warning","text":"boo","data":{}}',
    ),
    "list for an object": (
        "estimates",
        (
            '{"type":"EstimateRecord","frame_index":3,"capture_time_s":1000.1,"stage":2,'
            '"tracks":[1,2],"merged":[0,0,0,0]}'
        ),
    ),
    "top-level list": ("detections", "[1, 2, 3]"),
    "deep nesting": ("estimates", _nested(200_000)),
    "deep nesting in a record": (
        "events",
        '{"type":"Event","time_s":1000.3,"level":"warning","text":"x","data":'
        + _nested(100_000)
        + "}",
    ),
    "nesting just parseable, in a free-form payload": (
        "events",
        '{"type":"Event","time_s":1000.3,"level":"warning","text":"x","data":{"a":'
        + _nested(985)
        + "}}",
    ),
    "bool for an int": (
        "phases",
        (
            '{"type":"PhaseChange","time_s":1000.4,"phase":"search","previous":null,"reason":"x",'
            '"attempt":true}'
        ),
    ),
    "list for a level": (
        "events",
        '{"type":"Event","time_s":1000.5,"level":["warning"],"text":"x","data":{}}',
    ),
    "corners of the wrong shape": (
        "detections",
        (
            '{"type":"FrameDetections","frame_index":2,"capture_time_s":1000.05,"measurements":['
            '{"marker":"large","dictionary":"d","id":1,"corners_px":[1,2,3],"rvec":[0,0,0],'
            '"tvec_m":[0,0,1],"reprojection_error_px":0.1,"error":{"x_cm":0,"y_cm":0,"z_cm":1,'
            '"psi_deg":0},"vision_tilt_deg":0,"capture_time_s":1000.05}]}'
        ),
    ),
    "string in an array": (
        "detections",
        (
            '{"type":"FrameDetections","frame_index":2,"capture_time_s":1000.05,"measurements":['
            '{"marker":"large","dictionary":"d","id":1,"corners_px":[["a","b"],[1,2],[1,2],[1,2]],'
            '"rvec":[0,0,0],"tvec_m":[0,0,1],"reprojection_error_px":0.1,"error":{"x_cm":0,'
            '"y_cm":0,"z_cm":1,"psi_deg":0},"vision_tilt_deg":0,"capture_time_s":1000.05}]}'
        ),
    ),
    "frame entry with a string index": (
        "frames",
        '{"type":"Frame","index":"7","capture_time_s":1000.2,"file":"frames/0000001.png"}',
    ),
    "frame entry with an object for the file": (
        "frames",
        '{"type":"Frame","index":7,"capture_time_s":1000.2,"file":{"a":1}}',
    ),
}


@pytest.mark.parametrize("case", list(HOSTILE_LINES), ids=list(HOSTILE_LINES))
def test_a_record_of_the_wrong_shape_is_skipped_and_counted_by_every_reader(
    run, tmp_path, capsys, case
):
    stream, text = HOSTILE_LINES[case]
    whole = open_run(run).count(stream)
    _insert_line(run, stream, text)
    log = open_run(run)
    if stream == "frames":
        assert len(list(log.frame_entries())) == whole
    else:
        assert len(list(log.records(stream))) == whole
    skipped = [p for p in log.problems if p.stream == stream and p.line == 2]
    assert len(skipped) == 1, log.problems
    assert stream not in log.truncated  # counted as a bad record, not as a cut-off one

    assert main(["logs", "show", str(run)]) == 0
    out = capsys.readouterr().out
    assert f"SKIPPED {stream} line 2" in out and "1 record(s) in all" in out, out
    assert main(["plot", str(run), "--out", str(tmp_path / "plots")]) == 0
    plotted = ("estimates", "telemetry", "truth", "phases", "events")  # what plot reads
    assert ("SKIPPED" in capsys.readouterr().err) == (stream in plotted)
    assert main(["export", str(run), "--mcap", str(tmp_path / "o.mcap")]) == 0
    assert "SKIPPED" in capsys.readouterr().err
    assert main(["export", str(run), "--mp4", str(tmp_path / "o.mp4")]) == 0
    assert main(["logs", "list", "--logs-dir", str(run.parent)]) == 0
    assert run.name in capsys.readouterr().out


BAD_META: dict[str, object] = {
    "numeric start_time": {"start_time": 1234567890},
    "list start_time": {"start_time": ["2026"]},
    "string simulated": {"simulated": "yes"},
    "1e400 clock start": "1e400",
    "string clock start": {"clock_start_s": "24913.2"},
    "object for versions": {"versions": [1, 2]},
    "meta is a list": [1, 2],
    "deep nesting": "deep",
    "nesting just parseable": "deep-ish",
}


def _break_meta(run: Path, how: object) -> None:
    meta_path = run / layout.META_FILE
    if how == "1e400":
        text = meta_path.read_text().replace('"format_version": 1', '"clock_start_s": 1e400')
        meta_path.write_text(text)
    elif how == "deep":
        meta_path.write_text('{"start_time": ' + _nested(200_000) + "}")
    elif how == "deep-ish":  # parses, but would overflow an encoder's stack (export)
        meta = json.loads(meta_path.read_text())
        meta_path.write_text(json.dumps(meta)[:-1] + ', "extra": ' + _nested(985) + "}")
    elif isinstance(how, list):
        meta_path.write_text(json.dumps(how))
    else:
        assert isinstance(how, dict)
        _edit_meta(run, **how)


@pytest.mark.parametrize("case", list(BAD_META), ids=list(BAD_META))
def test_one_bad_meta_never_breaks_logs_list_and_the_run_still_shows(
    run, pristine, tmp_path, capsys, case
):
    good = Path(shutil.copytree(pristine, run.parent / "2026-01-02_120000_good"))
    _break_meta(run, BAD_META[case])
    runs = list_runs(run.parent)
    assert [r.name for r in runs] == [run.name, good.name]
    assert runs[0].outcome == "unreadable" and "meta.json" in (runs[0].problem or "")
    assert runs[1].outcome == "perched" and runs[1].problem is None
    assert main(["logs", "list", "--logs-dir", str(run.parent)]) == 0
    out = capsys.readouterr().out
    assert "unreadable: meta.json" in out and good.name in out
    assert main(["logs", "show", str(run)]) == 0
    assert "SKIPPED meta.json" in capsys.readouterr().out
    assert main(["plot", str(run), "--out", str(tmp_path / "plots")]) == 0
    assert main(["export", str(run), "--mcap", str(tmp_path / "o.mcap")]) == 0


@pytest.mark.parametrize(
    "summary",
    ['{"outcome": "perched", "duration_s": "10"}', '{"duration_s": 1e400}', "[]", _nested(10**5)],
    ids=["string duration", "1e400 duration", "list", "deep nesting"],
)
def test_a_bad_summary_is_listed_as_unreadable(run, capsys, summary):
    (run / layout.SUMMARY_FILE).write_text(summary)
    (info,) = list_runs(run.parent)
    assert info.outcome == "unreadable" and "summary.json" in (info.problem or "")
    assert main(["logs", "list", "--logs-dir", str(run.parent)]) == 0
    assert main(["logs", "show", str(run)]) == 0
    assert "SKIPPED summary.json" in capsys.readouterr().out


def test_values_the_writer_writes_as_nan_or_infinity_still_load(run):
    """Not every non-finite float is hostile: an age before the first packet is +inf and an
    unmeasured quality NaN, written as JSON's Infinity/NaN; only times must be finite."""
    _insert_line(
        run,
        "telemetry",
        '{"type":"LinkState","time_s":1000.2,"connected":false,"link_quality_pct":0,'
        '"uplink_rssi_dbm":null,"latency_ms":null,"setpoint_rate_hz":0,'
        '"last_packet_age_s":Infinity}',
    )
    log = open_run(run)
    links = [r for r in log.records("telemetry") if type(r).__name__ == "LinkState"]
    assert any(math.isinf(r.last_packet_age_s) for r in links)
    assert log.problems == []


# ---- rule 3: replay --check needs every frame ----------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    pytest.importorskip("groundstation.vision.perception")
    from test_logbook_replay import _record

    return _record(tmp_path_factory.mktemp("replay"), None, keep_empty=1)


def _delete_every_other_frame(run: Path) -> int:
    entries = [json.loads(line) for line in _lines(run / layout.FRAMES_INDEX)]
    gone = entries[::2]
    for e in gone:
        (run / e["file"]).unlink()
    return len(gone)


def _frames_outside(run: Path) -> int:
    for n in (3, 4, 5):
        _edit_frame_line(run, n, file=f"../../frame{n}.png")
        (run.parents[1] / f"frame{n}.png").write_bytes((run / "frames/0000001.png").read_bytes())
    return 3


def _frame_lines_of_wrong_shape(run: Path) -> int:
    _edit_frame_line(run, 1, index="2")
    _edit_frame_line(run, 6, capture_time_s=float("nan"))
    return 2


def _frame_symlinked_out(run: Path) -> int:
    name = json.loads(_lines(run / layout.FRAMES_INDEX)[10])["file"]
    shutil.copy(run / name, run.parents[1] / "out.png")
    (run / name).unlink()
    (run / name).symlink_to(run.parents[1] / "out.png")
    return 1


def _frame_unreadable(run: Path) -> int:
    name = json.loads(_lines(run / layout.FRAMES_INDEX)[7])["file"]
    (run / name).write_bytes(b"not a png")
    return 1


MISSING_FRAMES: dict[str, Callable[[Path], int]] = {
    "half the frame files deleted": _delete_every_other_frame,
    "frame files outside the run": _frames_outside,
    "frame lines of the wrong shape": _frame_lines_of_wrong_shape,
    "a frame symlinked out": _frame_symlinked_out,
    "an unreadable frame": _frame_unreadable,
}


def test_replay_check_of_an_intact_copy_is_identical(recorded, tmp_path, capsys):
    copy = Path(shutil.copytree(recorded, tmp_path / "logs" / recorded.name))
    assert main(["replay", str(copy), "--check"]) == 0
    assert "IDENTICAL" in capsys.readouterr().out


@pytest.mark.parametrize("case", list(MISSING_FRAMES), ids=list(MISSING_FRAMES))
def test_replay_check_fails_and_says_how_many_frames_are_missing(recorded, tmp_path, capsys, case):
    copy = Path(shutil.copytree(recorded, tmp_path / "logs" / recorded.name))
    n = MISSING_FRAMES[case](copy)
    assert main(["replay", str(copy), "--check"]) == 1
    captured = capsys.readouterr()
    assert "IDENTICAL" not in captured.out
    assert f"MISSING {n} frame(s)" in captured.out, captured.out
    assert f"replay --check: {n} frame(s)" in captured.err


# ---- a killed log stays readable ---------------------------------------------------------


@pytest.mark.parametrize("stream", ["estimates", "telemetry", "frames"])
def test_a_stream_cut_mid_record_reads_up_to_its_last_whole_record(run, stream):
    path = run / layout.stream_file(stream)
    lines = _lines(path)
    path.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2], encoding="utf-8")
    log = open_run(run)
    assert stream in log.truncated
    if stream == "frames":
        assert len(list(log.frames())) == len(lines) - 1
        assert log.frames_refused == 0
    else:
        assert len(list(log.records(stream))) == len(lines) - 1
    assert [p for p in log.problems if p.stream not in log.truncated] == []


NON_FINITE_VALUES: dict[str, tuple[str, str, str]] = {
    "inf yaw": ("telemetry", "DroneState", "yaw_deg"),
    "NaN roll": ("telemetry", "DroneState", "roll_deg"),
    "inf truth yaw": ("truth", "SimTruth", "yaw_deg"),
    "planner time in phase": ("planner", "PlannerTick", "time_in_phase_s"),
}


@pytest.mark.parametrize("value", ["Infinity", "-Infinity", "NaN", "1e300"])
@pytest.mark.parametrize("case", list(NON_FINITE_VALUES), ids=list(NON_FINITE_VALUES))
def test_a_non_finite_or_huge_value_is_kept_and_no_reader_breaks_on_it(
    run, tmp_path, capsys, case, value
):
    """NaN/inf in a value (not a time) is what the writer writes for a non-finite float: it
    is kept (the log says what happened) and no reader may crash on it (math.sin(inf)...)."""
    stream, type_name, key = NON_FINITE_VALUES[case]
    lines = _lines(run / layout.stream_file(stream))
    n = next(i for i, line in enumerate(lines) if f'"type":"{type_name}"' in line and i > 0)
    data = json.loads(lines[n])
    assert key in data
    text = json.dumps({**data, key: 0.0}).replace(f'"{key}": 0.0', f'"{key}": {value}')
    _insert_line(run, stream, text, at=n + 1)
    log = open_run(run)
    assert len(list(log.records(stream))) == len(lines) + 1
    assert log.problems == []
    assert main(["logs", "show", str(run)]) == 0
    assert main(["plot", str(run), "--out", str(tmp_path / "plots")]) == 0
    assert main(["export", str(run), "--mcap", str(tmp_path / "o.mcap")]) == 0
    assert main(["export", str(run), "--mp4", str(tmp_path / "o.mp4")]) == 0
    assert "SKIPPED" not in capsys.readouterr().err
