"""The `usdmat` shell: every registered command imports light, shows an example, and maps errors to exit codes."""

import pytest
from conftest import heavy_modules_loaded_by

from usdmat import cli
from usdmat.errors import EXIT_CODES, InputError


def test_every_command_has_help_with_an_example(capsys):
    for name in cli.COMMANDS:
        with pytest.raises(SystemExit) as exc:
            cli.main([name, "--help"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert "example:" in out and f"usdmat {name}" in out, name


def test_building_the_parser_imports_no_heavy_module():
    assert heavy_modules_loaded_by("from usdmat import cli; cli.build_parser()") == []


def test_user_errors_become_a_message_and_an_exit_code(monkeypatch, capsys):
    def boom(args):
        raise InputError("scan.tif: no such file")

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    args = parser.parse_args(["check", "x.usda"])
    monkeypatch.setattr(parser, "parse_args", lambda argv=None: args)
    args._run = boom
    assert cli.main(["check", "x.usda"]) == InputError.exit_code == 2
    err = capsys.readouterr().err
    assert "usdmat check: error: scan.tif: no such file" in err
    assert "Traceback" not in err


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "usage:" in capsys.readouterr().out


def test_exit_codes_are_documented_in_help(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    for code in EXIT_CODES:
        assert f"{code:>3}" in out
