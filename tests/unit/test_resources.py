"""Where an install that is not editable finds the shipped configs and models."""

from pathlib import Path

import pytest

import pdr.resources as resources


def installed(base: Path, with_data: bool) -> Path:
    """A fake ``resources.py`` installed under ``base`` (POSIX layout), data files or not."""
    module = base / "lib" / "python3.11" / "site-packages" / "pdr" / "resources.py"
    module.parent.mkdir(parents=True)
    module.touch()
    if with_data:
        (base / "share" / "pdr" / "configs").mkdir(parents=True)
    return module


@pytest.fixture
def no_home(monkeypatch):
    monkeypatch.delenv("PDR_HOME", raising=False)


def test_a_prefix_or_user_install_finds_its_own_share_folder(tmp_path, monkeypatch, no_home):
    # pip install --prefix DIR . / pip install --user .: the data files are in <base>/share/pdr,
    # where <base> is neither sys.prefix nor (with --prefix) the user base
    monkeypatch.setattr(resources, "__file__", str(installed(tmp_path / "base", True)))
    monkeypatch.setattr(resources.sys, "prefix", str(tmp_path / "venv"))
    assert resources.project_root() == tmp_path / "base" / "share" / "pdr"


def test_the_user_base_is_looked_at_too(tmp_path, monkeypatch, no_home):
    monkeypatch.setattr(resources, "__file__", str(installed(tmp_path / "elsewhere", False)))
    monkeypatch.setattr(resources.sys, "prefix", str(tmp_path / "venv"))
    installed(tmp_path / "user", True)
    monkeypatch.setattr(resources.site, "getuserbase", lambda: str(tmp_path / "user"))
    assert resources.project_root() == tmp_path / "user" / "share" / "pdr"


def test_nothing_found_names_every_place_looked_at(tmp_path, monkeypatch, no_home):
    monkeypatch.setattr(resources, "__file__", str(installed(tmp_path / "base", False)))
    monkeypatch.setattr(resources.sys, "prefix", str(tmp_path / "venv"))
    monkeypatch.setattr(resources.site, "getuserbase", lambda: str(tmp_path / "user"))
    with pytest.raises(FileNotFoundError, match="PDR_HOME") as e:
        resources.project_root()
    for place in (tmp_path / "base" / "share" / "pdr", tmp_path / "venv" / "share" / "pdr",
                  tmp_path / "user" / "share" / "pdr"):  # fmt: skip
        assert str(place) in str(e.value)
