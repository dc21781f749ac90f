"""Write scenarios/paper_52.toml: the 52 set-point tests of the paper's §VI-C, by a seeded rule.

The paper says only "52 tests … to reach various reference points for each axis, both in
independent movements and coupled movements (actuation happening at the same time on multiple
axes)". Our rule (written into the file's header too):

- start [0, 0, 4, 0] (x, y, z down, yaw; m, rad): 4 m deep so that ±2 m of heave stays 2 m
  below the surface and 4 m above the 10 m floor;
- step sizes per axis: x {1, 2, 4} m, y {1, 2, 2.5} m, z {1, 2} m, yaw {0.5, 1.0, 1.5} rad;
- 22 independent tests: every axis, every size, both signs (6 + 6 + 4 + 6);
- 30 coupled tests: 10 on two axes, 10 on three, 10 on all four; the axes of each test drawn
  without replacement, each step's size and sign drawn from the axis' set, all from
  numpy.random.default_rng(SEED);
- 120 s per test instead of the paper's 200 s (it keeps `make results` short; the largest
  steps rise in well under 60 s), the Table-2 plant and controller otherwise.

Run: .venv/bin/python tools/gen_paper52.py [-o scenarios/paper_52.toml]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

SEED = 52
START = (0.0, 0.0, 4.0, 0.0)
STEPS = {"x": (1.0, 2.0, 4.0), "y": (1.0, 2.0, 2.5), "z": (1.0, 2.0), "yaw": (0.5, 1.0, 1.5)}
AXES = tuple(STEPS)
COUPLED = ((2, 10), (3, 10), (4, 10))  # (axes per test, tests)
DURATION_S = 120.0
OUTPUT = Path(__file__).resolve().parent.parent / "scenarios" / "paper_52.toml"


def tests() -> list[tuple[str, tuple[float, float, float, float]]]:
    """(name, displacement) of the 52 tests, in order."""
    out = []
    for a, axis in enumerate(AXES):
        for size in STEPS[axis]:
            for sign in (1.0, -1.0):
                d = [0.0] * 4
                d[a] = sign * size
                out.append((f"{axis}{'+' if sign > 0 else '-'}{size:g}", tuple(d)))
    rng = np.random.default_rng(SEED)
    for count, n in COUPLED:
        for i in range(n):
            axes = sorted(rng.choice(len(AXES), size=count, replace=False))
            d = [0.0] * 4
            for a in axes:
                d[a] = float(rng.choice(STEPS[AXES[a]])) * (1.0 if rng.random() < 0.5 else -1.0)
            out.append((f"c{count}-{i + 1:02d}", tuple(d)))
    return out


def render() -> str:
    header = [line for line in __doc__.strip().splitlines()[2:-2]]
    lines = ["# The 52 set-point tests of the paper's §VI-C, written by tools/gen_paper52.py "
             "(do not edit:", "# rerun the generator). The rule:", "#"]
    lines += [f"# {line}".rstrip() for line in header]
    lines += ["", 'name = "paper-52"', "seed = 52", "", "[plant]", "delay_s = 2.0", "",
              "[controller]", 'kind = "kpio"', ""]
    for name, d in tests():
        goal = [s + v for s, v in zip(START, d, strict=True)]
        lines += ["[[task]]", f'name = "{name}"', f"start = {_list(START)}",
                  f"goal = {_list(goal)}", f"duration_s = {DURATION_S}", ""]
    return "\n".join(lines)


def _list(values) -> str:
    return "[" + ", ".join(f"{float(v):g}" if float(v) != int(v) else f"{float(v):.1f}"
                           for v in values) + "]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=OUTPUT)
    args = parser.parse_args()
    args.output.write_text(render(), encoding="utf-8")
    print(f"wrote {args.output} ({len(tests())} tests)")


if __name__ == "__main__":
    main()
