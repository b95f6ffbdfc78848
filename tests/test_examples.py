"""The examples run, say what they should, print no third-party output, and the README's
python snippets are byte-for-byte excerpts of them, so neither can rot.

An example marks each README excerpt as a region::

    # [readme:NAME]
    ...
    # [/readme:NAME]

Every ```python block of the README must equal one region's lines (the markers
excluded), and every region must appear in the README. The examples run as a user
runs them (``python examples/NAME.py --quick``, in a scratch directory), with their
short settings.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
README = ROOT / "README.md"
START = re.compile(r"^# \[readme:([a-z_]+)\]$")
END = re.compile(r"^# \[/readme:([a-z_]+)\]$")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TIMEOUT_S = 120  # per example with --quick (measured: 1-3 s alone; a cold numba cache and
#                  a busy machine take longer): catches a run that grew or hangs


def regions() -> dict[str, tuple[str, str]]:
    """``name -> (example file, text)`` of every marked region of every example."""
    found: dict[str, tuple[str, str]] = {}
    for path in sorted(EXAMPLES.glob("*.py")):
        name, lines = None, []
        for number, line in enumerate(path.read_text().splitlines(keepends=True), 1):
            stripped = line.rstrip("\n")
            start, end = START.match(stripped), END.match(stripped)
            if start:
                assert name is None, f"{path.name}:{number}: region {start[1]} inside {name}"
                name, lines = start[1], []
            elif end:
                assert end[1] == name, f"{path.name}:{number}: closes {end[1]}, open: {name}"
                assert name not in found, f"region {name} twice"
                found[name] = (path.name, "".join(lines))
                name = None
            elif name is not None:
                lines.append(line)
        assert name is None, f"{path.name}: region {name} is not closed"
    return found


def readme_python_blocks() -> list[str]:
    """The contents of the README's ```python blocks, as written."""
    return re.findall(r"^```python\n(.*?)^```$", README.read_text(), flags=re.S | re.M)


def test_readme_snippets_are_excerpts_of_the_examples():
    marked = regions()
    blocks = readme_python_blocks()
    assert len(blocks) >= len(marked) >= 7
    texts = {text: name for name, (_, text) in marked.items()}
    for block in blocks:
        assert block in texts, ("a README python block is not a region of examples/ "
                                f"(mark it there):\n{block}")
    shown = {texts[block] for block in blocks}
    assert shown == set(marked), f"regions not in the README: {set(marked) - shown}"
    # The README says where each excerpt comes from, right above it.
    text = README.read_text()
    for name, (file, region) in marked.items():
        before = text[:text.index(f"```python\n{region}```")].rstrip().rsplit("\n\n", 1)[-1]
        assert f"examples/{file}" in before, (name, before)


def _check_controller(out: str, _: Path) -> None:
    held, fault = map(int, re.search(r"held on (\d+) steps \(the fault lasts (\d+)\)",
                                     out).groups())
    assert 0.9 * fault <= held <= fault, (held, fault)  # saturated while faulted, only
    assert abs(float(re.search(r"final valve error ([-+.\d]+) deg", out)[1])) < 2.0


def _check_taguchi(out: str, _: Path) -> None:
    searches, steps = map(int, re.search(r"(\d+) searches over (\d+) steps", out).groups())
    assert searches == -(-steps // 50)  # every 50 ms at the 1 ms step, the first included
    low, high = map(float, re.search(r"joint weights from ([\d.e+]+) to ([\d.e+]+)",
                                     out).groups())
    assert 0 < low < 1140 < high  # the search moved the paper's W_fixed both ways


def _check_own_matrix(out: str, _: Path) -> None:
    assert out.startswith("optimal {'front_left'")
    assert "next step: optimal" in out
    assert float(re.search(r"max \|tau - qp\| ([\d.e+-]+)", out)[1]) < 1e-9


def _check_saturation(out: str, _: Path) -> None:
    assert out.startswith("infeasible: achieved [127.28")
    assert "(rows [0 2])" in out  # surge and yaw unmet, sway met
    assert "at upper: ['front_left', 'front_right'] at lower: ['rear_left', 'rear_right']" in out
    assert "wpi: bounds_violated" in out


def _check_valve_turn(out: str, cwd: Path) -> None:
    for name in ("fixed", "qp"):
        line = next(line for line in out.splitlines() if line.startswith(f"{name}:"))
        assert "'failed': 0" in line and "bound violation 0," in line, line
    assert "'optimal': 4001" in out  # qp, every step of the 4 s run
    figure = cwd / "valve_turn.png"
    assert figure.read_bytes()[:8] == PNG_SIGNATURE
    import matplotlib.image

    assert matplotlib.image.imread(figure).std() > 0


def _check_uvms_problem(out: str, _: Path) -> None:
    assert "\noptimal {'Fx'" in out
    assert "at rest, u = [0. 0. 0. 0.]" in out
    u = np.array(re.search(r"u = \[([^\]]+)\]", out)[1].split(), dtype=float)
    assert abs(u[3]) > 0.5  # mid-turn the valve is pushed against its friction


def _check_check_allocator(out: str, _: Path) -> None:
    assert out.startswith("Counter({'bounds_violated': ")


def _check_policies_and_faults(out: str, _: Path) -> None:
    lines = dict(line.split(":", 1) for line in out.splitlines())
    achieved = {label.strip(): np.array(re.search(r"achieved \[([^\]]+)\]", text)[1].split(),
                                        dtype=float) for label, text in lines.items()
                if "achieved" in text}
    assert all("infeasible" in lines[label] for label in
               ("least residual", "     yaw first", "direction kept"))
    demand = np.array([160.0, 20.0, 8.0])
    assert abs(achieved["yaw first"][2] - 8.0) < abs(achieved["least residual"][2] - 8.0)
    scale = float(re.search(r"scale ([\d.]+)", lines["direction kept"])[1])
    np.testing.assert_allclose(achieved["direction kept"], scale * demand, atol=0.01)
    assert "infeasible" in lines["step  0"] and "optimal" in lines["step 19"]  # slewing up
    assert "infeasible" in lines["step 20"]  # the fault: the others slew to take over
    assert "optimal, tau [  0. " in lines["step 39"]


CHECKS = {
    "policies_and_faults": _check_policies_and_faults,
    "controller_loop": _check_controller,
    "taguchi_loop": _check_taguchi,
    "own_matrix": _check_own_matrix,
    "saturation": _check_saturation,
    "valve_turn": _check_valve_turn,
    "uvms_problem": _check_uvms_problem,
    "check_allocator": _check_check_allocator,
}


class ThirdPartyOutputError(AssertionError):
    """An example's stderr was not empty."""


def test_every_example_is_checked():
    assert {path.stem for path in EXAMPLES.glob("*.py")} == set(CHECKS)


@pytest.mark.parametrize("name", list(CHECKS))
def test_example_runs(tmp_path, name):
    start = time.perf_counter()
    done = subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), "--quick"],
                          capture_output=True, text=True, cwd=tmp_path, timeout=TIMEOUT_S)
    seconds = time.perf_counter() - start
    print(f"{name}: {seconds:.2f} s\n{done.stdout}")
    assert done.returncode == 0, done.stderr
    CHECKS[name](done.stdout, tmp_path)
    if done.stderr:
        raise ThirdPartyOutputError(done.stderr)
