"""The command line: every subcommand is registered and the fly options validate."""

import subprocess
import sys

import pytest

from groundstation.cli import COMMAND_MODULES, build_parser, main
from groundstation.commands.fly import profile_options
from groundstation.profile import load_with_overrides


def test_every_command_is_registered_and_has_help(capsys):
    parser = build_parser()
    names = {a.dest for a in parser._subparsers._group_actions[0]._choices_actions}
    assert names == {m.replace("_", "-") for m in COMMAND_MODULES}
    for name in names:
        with pytest.raises(SystemExit) as info:
            main([name, "--help"])
        assert info.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_help_does_not_import_heavy_modules():
    code = (
        "import sys; from groundstation.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('cv2', 'cflib', 'textual', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _args(*argv):
    return build_parser().parse_args(["fly", *argv])


def test_fly_flags_and_set_override_reach_the_profile(tmp_path):
    sim = tmp_path / "sim.toml"
    sim.write_text("[sim]\nradio_latency_ms = 150.0\n")
    p = load_with_overrides(
        **profile_options(
            _args(
                "--sim",
                "--seed",
                "7",
                "--radio-loss",
                "0.05",
                "--sim-profile",
                str(sim),
                "--set",
                "planner.search_time_s=5",
                "--start",
                "0.1,0.2,0.0",
                "--no-log",
            )
        )
    )
    assert p.sim.seed == 7 and p.sim.radio_loss_rate == 0.05 and p.sim.radio_latency_ms == 150.0
    assert p.planner.search_time_s == 5 and p.sim.start_position_m == (0.1, 0.2, 0.0)
    assert p.logbook.enabled is False


def test_fly_bad_override_names_the_key(capsys):
    assert main(["fly", "--sim", "--headless", "--set", "planner.serch_time_s=5"]) == 2
    err = capsys.readouterr().err
    assert "planner.serch_time_s: unknown key" in err and "planner.search_time_s" in err
    assert main(["fly", "--sim", "--headless", "--radio-loss", "1.5"]) == 2
    assert "sim.radio_loss_rate = 1.5" in capsys.readouterr().err


def test_a_reader_that_leaves_the_pipe_early_is_no_traceback():
    """`groundstation logs show RUN | head`: the command's next write raises BrokenPipeError;
    the CLI ends quietly (rc 0) instead of printing a traceback."""
    code = (
        "import sys\n"
        "import groundstation.commands.profile as cmd\n"
        "def run(args):\n"
        "    raise BrokenPipeError(32, 'Broken pipe')\n"
        "cmd.run = run\n"
        "from groundstation.cli import main\n"
        "sys.exit(main(['profile', 'list']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
