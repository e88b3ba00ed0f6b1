"""The optional extras: the error that names the extra to install, and when it is raised."""

from __future__ import annotations

import pytest

from pdr import extras
from pdr.cli.main import main
from pdr.extras import MissingExtraError, missing_extra, require


@pytest.fixture
def absent(monkeypatch):
    """A module of a (made-up) extra that is not installed."""
    monkeypatch.setitem(extras.EXTRAS, "pdr_absent_module", "absent")
    return "pdr_absent_module"


def test_require_names_the_extra_of_a_missing_module(absent):
    with pytest.raises(MissingExtraError) as e:
        require(f"{absent}.sub", "pdr.thing")
    assert str(e.value) == (
        "pdr.thing needs pdr_absent_module, in the 'absent' extra: pip install 'pdr[absent]'"
    )
    assert isinstance(e.value, ImportError) and e.value.extra == "absent"
    assert require("json", "x").dumps([1]) == "[1]"


def test_only_a_missing_module_of_an_extra_is_blamed_on_the_extra(absent):
    assert missing_extra(ModuleNotFoundError(name=absent)) == absent
    assert missing_extra(ModuleNotFoundError(name=f"{absent}.sub")) == absent
    assert missing_extra(ModuleNotFoundError(name="torch")) is None  # installed here
    assert missing_extra(ModuleNotFoundError(name="torch._not_a_module")) is None
    assert missing_extra(ModuleNotFoundError(name="not_of_an_extra")) is None
    with pytest.raises(ModuleNotFoundError, match="not_of_an_extra"):
        require("not_of_an_extra", "x")


def test_the_cli_reports_a_missing_extra_in_one_line_with_status_2(absent, monkeypatch, capsys):
    from pdr.cli import cmd_info

    def needs_it(args):
        require(absent, "pdr.thing")

    monkeypatch.setattr(cmd_info, "run", needs_it)
    assert main(["info", "WALK"]) == 2
    assert capsys.readouterr().err == (
        "pdr: error: pdr info needs pdr_absent_module, in the 'absent' extra: "
        "pip install 'pdr[absent]'\n"
    )

    def broken(args):
        import not_of_an_extra  # noqa: F401

    monkeypatch.setattr(cmd_info, "run", broken)
    with pytest.raises(ModuleNotFoundError):  # a bug, not a missing extra: the traceback
        main(["info", "WALK"])
