"""Start-up: ``pdr <cmd> --help`` and the light commands import no heavy package they do not use.

Each check runs ``pdr.cli.main.main`` in a fresh interpreter and lists the heavy packages in
``sys.modules`` after each command (what a command imports, not how long it takes).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from pdr.cli import cmd_evaluate, cmd_simulate
from pdr.cli.main import _subcommand_names

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "imu_export.csv"
HEAVY = ("torch", "lightning", "onnxruntime", "matplotlib")
# Runs each argv in turn; prints {argv: heavy packages first imported by it}.
SCRIPT = """
import json, sys
from pdr.cli.main import main
heavy, seen = {heavy!r}, {{}}
for argv in {argvs!r}:
    try:
        main(argv)
    except SystemExit:
        pass
    seen[" ".join(argv)] = [m for m in heavy if m in sys.modules]
print(json.dumps(seen))
"""


def imported(argvs: list[list[str]]) -> dict[str, list[str]]:
    """The heavy packages in ``sys.modules`` after each command of ``argvs``, run in turn."""
    script = SCRIPT.format(heavy=HEAVY, argvs=argvs)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         check=True, cwd=REPO)  # fmt: skip
    return json.loads(out.stdout.splitlines()[-1])


LIGHT_HELP = _subcommand_names()


def test_help_of_every_subcommand_imports_no_heavy_package():
    seen = imported([["--help"]] + [[c, "--help"] for c in LIGHT_HELP])
    assert len(seen) == len(LIGHT_HELP) + 1
    assert seen == {cmd: [] for cmd in seen}


def test_convert_info_and_a_classical_detector_import_no_torch(tmp_path):
    walk, stance = str(tmp_path / "walk"), str(tmp_path / "stance.csv")
    argvs = [
        ["convert", "csv", str(EXAMPLE), walk],
        ["info", "--no-detect", walk],
        ["detect", walk, "--detector", "shoe", "--out", stance],
    ]
    seen = imported(argvs)
    assert Path(stance).is_file()  # every command ran to its end
    assert seen == {" ".join(a): [] for a in argvs}


def test_the_light_choices_are_the_libraries_names():
    from pdr.metrics import ALIGNMENTS
    from pdr.sim.gait import SPEEDS
    from pdr.sim.paths import PATHS
    from pdr.sim.sensors import BIAS_PRESETS

    assert cmd_simulate.PATHS == PATHS and cmd_simulate.SPEEDS == SPEEDS
    assert cmd_simulate.BIASES == tuple(BIAS_PRESETS)
    assert cmd_evaluate.ALIGNMENTS == ALIGNMENTS
