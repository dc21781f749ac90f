"""`kpiod fit DATA... -o MODEL` — fit the Koopman model, print Table 1, design the gains, save.

Training data: `.kprec` recordings of an identification flight (`kpiod ctl identify`) or of
manual teleoperation (`kpiod/analysis/training.py`; `--split-s` cuts them into runs), teleop npz
files in the column format of `kpiod/sim/teleop.py` (one array per column: t, run, x, y, z, yaw,
u, v, w, r, valid, cmd_x … cmd_n, stick_*), or `--generate` to make the paper-sized set (20
runs × 4,400 samples at 25 Hz, STABILIZE, no delay) with the simulator. The last `--holdout` runs
are held out for validation. The table compares, per DOF, the open-loop RMSE of the Koopman model
(re-lifted) on the held-out runs with a linear DMDc fit on the same data and the Fossen model
linearised at the data's RMS speed.

Output: one progress line per stage on stderr (the wall time since the start); the quality gate
before the gain design — a Koopman model whose held-out RMSE exceeds DMDc's by more than
`GATE_TOLERANCE` on any DOF is not written (exit 1, the figures on stderr) unless `--force`
(docs/decisions/0300-fit-quality-gate.md); then the table, and last the file written with the
configuration key that selects it.

Gains — the controllers' gain design: designed on the model the predictor runs (re-lifted,
reduced) and stored in the model file with their radius and time constant
(`kpiod/control/design.py`): the diagonal structured gain (it beat the DARE gain in closed loop,
docs/decisions/0005-diagonal-observer-gain.md) for kpio-exact's observer (h = 0) and for the
kpio and kpo chains at every link length h in PROPAGATED_H; the kpio chain with one discrepancy
for all its links and its discrepancy gains ℓ the largest within the chain's peak-gain bound
(`design.chain_discrepancy_gains`; `--chain-discrepancy-gains` sets them; docs/decisions/0230,
0231). The daemon only re-checks them. Same data and seed → same file bytes.

`kpiod fit --redesign MODEL -o OUT` designs the gains again for the model of an existing model
file, keeping its model (and its metadata) bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from kpiod import DT_S
from kpiod.control.design import (
    SHIPPED_VELOCITY_INNOVATION_FILTER,
    DiagonalGains,
    chain_discrepancy_gains,
    design_link,
)

HYDRO = ("|u|u", "|v|v", "|w|w", "|r|r", "uv", "ur", "vr")
PROPAGATED_H = (1, 2, 3, 4, 5)
"""Link lengths (ticks) designed for the kpio and kpo chains: longer ones exceed the 10 s link
time constant with the diagonal gain, and every τ from 35 to 65 ticks is divisible by 1 or 5."""
DOF = ("u", "v", "w", "r")


def add_arguments(p) -> None:
    p.add_argument("data", nargs="*", help="recordings (.kprec: an identification flight or "
                   "teleoperation) or teleop npz files")
    p.add_argument("-o", "--output", required=True, help="model file to write (.npz)")
    p.add_argument("--generate", action="store_true", help="generate the training data with the simulator")
    p.add_argument("--seed", type=int, default=7, help="teleop generator seed (with --generate)")
    p.add_argument("--holdout", type=int, default=3, help="runs held out for validation")
    p.add_argument("--split-s", type=float, default=None,
                   help="cut .kprec recordings into runs of this length (s)")
    p.add_argument("--n-rbf", type=int, default=16)
    p.add_argument("--ridge", type=float, default=1e-6,
                   help="ridge weight per snapshot pair (1e-6: docs/fitting.md, the low-speed response)")
    p.add_argument("--width-scale", type=float, default=1.0)
    p.add_argument("--no-design", action="store_true", help="skip the gain design")
    p.add_argument("--k-velocity", type=float, default=DiagonalGains.k_velocity,
                   help="observer gain κ on the measured velocities, (0, 1] "
                        "(docs/decisions/0012-velocity-gain-against-delay-error.md)")
    p.add_argument("--k-pose", type=float, default=DiagonalGains.k_pose,
                   help="observer gain κ on the measured pose, (0, 1]")
    p.add_argument("--velocity-innovation-filter", type=float, default=SHIPPED_VELOCITY_INNOVATION_FILTER,
                   metavar="BETA",
                   help="low-pass β in [0, 1) on link 1's DVL velocity innovation of the kpio/kpo chains, "
                        "stored with their designs (0: off; kpiod/control/chain.py; "
                        "docs/decisions/0013-velocity-innovation-filter.md)")
    p.add_argument("--chain-discrepancy-gains", type=float, nargs=2, metavar=("L_POSE", "L_VELOCITY"),
                   default=None,
                   help="discrepancy gains ℓ of the kpio chain (one discrepancy for all links), in "
                        "(0, 1); default: the largest within the chain's peak-gain bound "
                        "(docs/decisions/0231-chain-peak-gain-bound.md)")
    p.add_argument("--redesign", metavar="MODEL",
                   help="design the gains again for the model of this model file (kept bit for bit)")
    p.add_argument("--force", action="store_true",
                   help="write the model even when the quality gate refuses it (worse than DMDc "
                        "on the held-out runs)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args) -> int:
    from kpiod.model.fit import fit_dmdc, fit_model
    from kpiod.model.modelfile import save_model
    from kpiod.model.validation import open_loop_rmse, worse_than
    from kpiod.sim import teleop
    from kpiod.sim.fossen_linear import FossenLinear

    for name in ("k_velocity", "k_pose"):
        if not 0.0 < getattr(args, name) <= 1.0:
            print(f"kpiod fit: --{name.replace('_', '-')} must be in (0, 1], got {getattr(args, name)}",
                  file=sys.stderr)
            return 2
    if not 0.0 <= args.velocity_innovation_filter < 1.0:
        print("kpiod fit: --velocity-innovation-filter must be in [0, 1), "
              f"got {args.velocity_innovation_filter}", file=sys.stderr)
        return 2
    if args.chain_discrepancy_gains is not None and not all(
            0.0 < g < 1.0 for g in args.chain_discrepancy_gains):
        print("kpiod fit: --chain-discrepancy-gains must be in (0, 1), "
              f"got {args.chain_discrepancy_gains}", file=sys.stderr)
        return 2
    progress = Progress()
    diagonal = DiagonalGains(k_pose=args.k_pose, k_velocity=args.k_velocity)
    if args.redesign:
        from kpiod.model.modelfile import ModelFileError, load_model

        try:
            model = load_model(args.redesign).model
        except ModelFileError as exc:
            print(f"kpiod fit: {exc}", file=sys.stderr)
            return 2
        try:
            arrays, designs = design_gains(model, args, diagonal, progress)
        except ValueError as exc:
            print(f"kpiod fit: {exc}; set them with --chain-discrepancy-gains", file=sys.stderr)
            return 2
        save_model(args.output, model, extra_arrays=arrays, extra_meta={"designs": designs})
        if args.json:
            print(json.dumps({"designs": designs}, default=float))
        print(written_text(args.output))
        return 0
    if args.generate:
        progress(f"generating 20 × 4,400 teleop samples (seed {args.seed}) …")
        data = teleop.generate(teleop.TeleopConfig(seed=args.seed))
        runs = teleop.to_runs(data)
    elif args.data:
        from kpiod.analysis.training import runs_from_recording
        from kpiod.record.format import RecordingError

        runs = []
        for path in args.data:
            progress(f"reading {path} …")
            try:
                read = (runs_from_recording(path, split_s=args.split_s)
                        if path.endswith(".kprec") else teleop.to_runs(teleop.load(path)))
            except (OSError, ValueError, RecordingError) as error:
                print(f"kpiod fit: {path}: {error}", file=sys.stderr)
                return 2
            progress(f"{path}: {describe_runs(read)}")
            runs += read
    else:
        print("kpiod fit: give DATA files or --generate", file=sys.stderr)
        return 2
    if len(runs) <= args.holdout:
        hint = " (a recording: cut it into runs with --split-s, e.g. 30)" if args.split_s is None \
            and any(path.endswith(".kprec") for path in args.data) else ""
        print(f"kpiod fit: {len(runs)} runs, need more than --holdout {args.holdout}{hint}",
              file=sys.stderr)
        return 2
    train, hold = runs[: len(runs) - args.holdout], runs[len(runs) - args.holdout:]
    progress(f"training on {describe_runs(train)}; {describe_runs(hold)} held out")
    progress(f"fitting the Koopman model ({args.n_rbf} RBFs + {len(HYDRO)} hydrodynamic terms) …")
    try:
        model, report = fit_model(train, hold, n_rbf=args.n_rbf, hydro=HYDRO, ridge=args.ridge,
                                  width_scale=args.width_scale, seed=0, dt_s=DT_S)
        progress("fitting the baselines (DMDc, linearised Fossen) …")
        dmdc, _ = fit_dmdc(train, hold, ridge=args.ridge, dt_s=DT_S)
        fossen = FossenLinear.from_runs(train)
        progress("rolling every model out over the held-out runs …")
        with np.errstate(over="ignore", invalid="ignore"):
            table = {
                "koopman": open_loop_rmse(model, hold, relift=True).tolist(),
                "koopman_no_relift": open_loop_rmse(model, hold, relift=False).tolist(),
                "dmdc": open_loop_rmse(dmdc, hold, relift=False).tolist(),
                "fossen_linearised": open_loop_rmse(fossen, hold, relift=False).tolist(),
            }
    except ValueError as error:  # no valid sample or window in the runs
        print(f"kpiod fit: {error}; give longer runs (--split-s) or hold fewer out (--holdout)",
              file=sys.stderr)
        return 2
    worse = worse_than(table["koopman"], table["dmdc"], GATE_TOLERANCE)
    gate = gate_text(table, worse)
    if worse and not args.force:
        if not args.json:
            print_table(table, report)
        print(f"kpiod fit: not writing {args.output}: {gate}; more or richer data usually "
              f"fixes it (a longer `kpiod ctl identify`, every axis; {describe_runs(train)} "
              "trained this one); --force writes it anyway", file=sys.stderr)
        return 1
    progress(("written anyway (--force): " if worse else "") + gate)
    model.metadata["table1_open_loop_rmse"] = table
    model.metadata["training_source"] = "sim" if args.generate else "data"
    try:
        arrays, designs = ({}, {}) if args.no_design else design_gains(model, args, diagonal, progress)
    except ValueError as exc:
        print(f"kpiod fit: {exc}; set them with --chain-discrepancy-gains", file=sys.stderr)
        return 2
    save_model(args.output, model, extra_arrays=arrays, extra_meta={"designs": designs})
    written = written_text(args.output)
    if args.json:
        out = {"table1": table, "fit": report.as_dict()["fit"], "designs": designs,
               "gate": {"passed": not worse, "worse": worse}, "model": str(args.output)}
        print(json.dumps(out, default=float))
        progress(written)
    else:
        print_table(table, report)
        print(written)
    return 0


GATE_TOLERANCE = 0.1
"""The Koopman model is refused when on any DOF its held-out open-loop RMSE exceeds DMDc's by
more than this fraction (docs/decisions/0300-fit-quality-gate.md)."""


class Progress:
    """One line per stage on stderr: elapsed wall time since the fit began, then the stage."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def __call__(self, text: str) -> None:
        print(f"kpiod fit [{time.monotonic() - self._t0:5.1f} s] {text}", file=sys.stderr,
              flush=True)


def describe_runs(runs: list) -> str:
    """'N runs, T s (V % valid)' at the loop rate."""
    samples = sum(len(run.nu) for run in runs)
    valid = sum(int(run.usable.sum()) for run in runs)
    return (f"{len(runs)} run{'s' if len(runs) != 1 else ''}, {samples * DT_S:.0f} s "
            f"({100.0 * valid / max(samples, 1):.0f} % valid)")


def gate_text(table: dict, worse: list[tuple[str, float, float]]) -> str:
    """The quality gate's verdict with its numbers (held-out open-loop RMSE)."""
    def row(name: str) -> str:
        return ", ".join(f"{d} {v:.4f}" for d, v in zip(DOF, table[name], strict=True))

    head = ("quality gate: the Koopman model's held-out error exceeds the DMDc baseline's by "
            f"more than {GATE_TOLERANCE:.0%} on " + "; ".join(
                f"{d} ({c:.4f} vs {b:.4f})" if math.isfinite(c) else f"{d} (diverged)"
                for d, c, b in worse)
            if worse else "quality gate passed: the Koopman model is no worse than DMDc on any "
                          f"DOF (within {GATE_TOLERANCE:.0%})")
    return (f"{head} — held-out open-loop RMSE (m/s, rad/s): Koopman {row('koopman')}; "
            f"DMDc {row('dmdc')}; linearised Fossen {row('fossen_linearised')}")


def written_text(path: str) -> str:
    """The last line: the file written and the configuration key that selects it."""
    absolute = Path(path).resolve()
    digest = hashlib.sha256(absolute.read_bytes()).hexdigest()
    return (f"wrote {absolute} (sha256 {digest[:16]}…); to fly it set [controller] "
            f'model_file = "{absolute}" in the daemon\'s configuration and restart kpiod')


def design_gains(model, args, diagonal: DiagonalGains, progress) -> tuple[dict, dict]:
    """Every stored design (arrays, meta by key): kpio-exact's observer, the kpo and kpio links."""
    from dataclasses import replace

    if args.chain_discrepancy_gains is None:
        progress("bounding the kpio chain's discrepancy gains by its peak gain …")
        chain = chain_discrepancy_gains(model, diagonal, beta=args.velocity_innovation_filter)
        progress(f"kpio chain: ℓ_pose {chain.l_pose}, ℓ_velocity {chain.l_velocity}")
    else:
        l_pose, l_velocity = args.chain_discrepancy_gains
        chain = replace(diagonal, l_pose=l_pose, l_velocity=l_velocity)
    arrays, designs = {}, {}
    plan = [("kpio-exact", 0, "kpio-exact/h0")]
    plan += [(name, h, f"{name}/propagated/h{h}") for name in ("kpo", "kpio") for h in PROPAGATED_H]
    for i, (name, h, key) in enumerate(plan, start=1):
        progress(f"designing {key} ({i}/{len(plan)}) …")
        beta = 0.0 if name == "kpio-exact" else args.velocity_innovation_filter
        gains, meta = design_link(model, name, h, relift=True, structure="diagonal",
                                  diagonal=chain if name == "kpio" else diagonal,
                                  velocity_innovation_filter=beta,
                                  shared_discrepancy=name == "kpio")
        arrays[key + "/K"] = gains["K"]
        arrays[key + "/K_full"] = gains["K_full"]
        designs[key] = meta
    return arrays, designs


PAPER_TABLE1 = {"koopman": (0.0880, 0.0601, 0.0428, 0.3438), "classical": (0.1333, 0.0870, 0.0622, 0.6127)}


def print_table(table: dict, report) -> None:
    print("Open-loop RMSE on the held-out runs (m/s, m/s, m/s, rad/s) — Table 1 method")
    print(f"{'model':<28}" + "".join(f"{d:>10}" for d in DOF))
    for name, values in table.items():
        print(f"{name:<28}" + "".join(f"{v:>10.4f}" for v in values))
    for name, values in PAPER_TABLE1.items():
        print(f"{'paper ' + name + ' (pool)':<28}" + "".join(f"{v:>10.4f}" for v in values))
    fit = report.as_dict()["fit"]
    print(f"rho(A_v) = {fit['rho']:.4f}, cond(V) = {fit['cond_v']:.3g}, pairs = {fit['n_pairs']}")
