"""Plot the digital twin over one bend/straighten cycle per direction: docs/img/simulator.png.

Both sensors sit at section 5 (the tip joint). Actuator A goes 0 -> 1440 -> 0 in 10-step
increments, then B does the same, as a trial does: move, settle, average a few samples. The plot
shows the tip and joint angles, E_L and E_R, and R_L and R_R against steps, bend (solid) and
straighten (dashed), and the shapes at a few step counts. It also prints the numbers quoted in
docs/simulator.md. Usage: ``.venv/bin/python scripts/plot_simulator.py [--out PATH]``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cdmsense.clock import ManualClock
from cdmsense.sim.params import TwinParams
from cdmsense.sim.world import ActuatorName, TwinWorld

SETTLE_S = 0.5
SAMPLES_PER_STEP = 5
SAMPLE_INTERVAL_S = 0.05
SECTION = 5
SHAPE_STEPS = (0, 360, 720, 1080, 1440)


@dataclass
class Branch:
    steps: list[int] = field(default_factory=list)
    tip_deg: list[float] = field(default_factory=list)
    joint1_deg: list[float] = field(default_factory=list)
    joint5_deg: list[float] = field(default_factory=list)
    el_mm: list[float] = field(default_factory=list)
    er_mm: list[float] = field(default_factory=list)
    rl: list[float] = field(default_factory=list)
    rr: list[float] = field(default_factory=list)
    rl_std: list[float] = field(default_factory=list)
    shapes: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def record(world: TwinWorld, clock: ManualClock, branch: Branch, steps: int) -> None:
    reads = []
    for _ in range(SAMPLES_PER_STEP):
        clock.advance(SAMPLE_INTERVAL_S)
        world.advance()
        reads.append(world.rfs_adc())
    adc = np.array(reads)
    el, er = world.encoder_mm()
    angles = world.joint_angles_deg()
    branch.steps.append(steps)
    branch.tip_deg.append(world.tip_angle_deg)
    branch.joint1_deg.append(float(angles[0]))
    branch.joint5_deg.append(float(angles[4]))
    branch.el_mm.append(el)
    branch.er_mm.append(er)
    branch.rl.append(float(adc[:, 0].mean()))
    branch.rr.append(float(adc[:, 1].mean()))
    branch.rl_std.append(float(adc[:, 0].std(ddof=1)))
    if steps in SHAPE_STEPS:
        branch.shapes[steps] = (world.centerline_mm(), world.joint_positions_mm())


def cycle(world: TwinWorld, clock: ManualClock, actuator: ActuatorName,
          params: TwinParams) -> tuple[Branch, Branch]:
    bend, straighten = Branch(), Branch()
    up = list(range(0, params.max_steps + 1, 10))
    for phase, targets in ((bend, up), (straighten, up[-2::-1])):
        for target in targets:
            world.move_actuator(actuator, target)
            clock.advance(world.motion_end_s() - world.t_s if world.moving else 0.0)
            world.advance()
            clock.advance(SETTLE_S)
            world.advance()
            record(world, clock, phase, target)
    return bend, straighten


def width(bend: list[float], straighten: list[float]) -> float:
    """Largest gap between the branches at equal step counts (straighten runs backwards)."""
    b = np.array(bend[:-1])
    s = np.array(straighten[::-1])
    return float(np.max(np.abs(s - b)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/img/simulator.png"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    params = TwinParams(seed=args.seed)
    clock = ManualClock()
    world = TwinWorld(params, clock)
    world.move_rack_by_hand("B", params.section_depth_counts(SECTION))
    world.zero_encoders()  # E as the trial reads it: the change from the straight pose
    clock.advance(30.0)
    world.advance()
    noise = np.array([world.rfs_adc() for _ in range(2000)])
    a_bend, a_back = cycle(world, clock, "A", params)
    b_bend, b_back = cycle(world, clock, "B", params)

    fig, axes = plt.subplots(4, 2, figsize=(12, 15), constrained_layout=True)
    for col, (name, bend, back) in enumerate((("A (+)", a_bend, a_back),
                                              ("B (−)", b_bend, b_back))):
        ax = axes[0, col]
        for values, label, color in ((bend.tip_deg, "tip", "k"),
                                     (bend.joint5_deg, "joint 5", "tab:red"),
                                     (bend.joint1_deg, "joint 1", "tab:blue")):
            ax.plot(bend.steps, values, color=color, label=f"{label}, bend")
        for values, color in ((back.tip_deg, "k"), (back.joint5_deg, "tab:red"),
                              (back.joint1_deg, "tab:blue")):
            ax.plot(back.steps, values, color=color, ls="--")
        ax.plot([], [], color="grey", ls="--", label="straighten (dashed)")
        ax.set_title(f"actuator {name}: tangent angles (dashed: straightening)")
        ax.set_ylabel("angle (°)")
        ax.legend(loc="upper left" if col == 0 else "lower left", fontsize=8)

        ax = axes[1, col]
        ax.plot(bend.steps, bend.el_mm, color="tab:green", label="E_L bend")
        ax.plot(back.steps, back.el_mm, color="tab:green", ls="--", label="E_L straighten")
        ax.plot(bend.steps, bend.er_mm, color="tab:purple", label="E_R bend")
        ax.plot(back.steps, back.er_mm, color="tab:purple", ls="--", label="E_R straighten")
        ax.set_title(f"encoders, both RFS tips at section {SECTION} (zeroed straight)")
        ax.set_ylabel("E (mm)")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.legend(fontsize=8)

        ax = axes[2, col]
        ax.plot(bend.steps, bend.rl, color="tab:green", label="R_L bend")
        ax.plot(back.steps, back.rl, color="tab:green", ls="--", label="R_L straighten")
        ax.plot(bend.steps, bend.rr, color="tab:purple", label="R_R bend")
        ax.plot(back.steps, back.rr, color="tab:purple", ls="--", label="R_R straighten")
        ax.set_title("RFS dividers (ADC, mean of 5 samples): each feels its own side")
        ax.set_ylabel("ADC value")
        ax.set_xlabel(f"actuator {name[0]} position (steps)")
        ax.legend(fontsize=8)

        ax = axes[3, col]
        for steps in SHAPE_STEPS:
            line, joints = bend.shapes[steps]
            ax.plot(line[:, 0], line[:, 1], color="tab:orange", lw=2)
            ax.plot(joints[:, 0], joints[:, 1], "o", color="tab:red", ms=4)
            ax.annotate(str(steps), line[-1], fontsize=8, xytext=(3, 3),
                        textcoords="offset points")
        if 720 in back.shapes:
            line, _ = back.shapes[720]
            ax.plot(line[:, 0], line[:, 1], color="tab:orange", lw=1, ls="--",
                    label="720 steps, straightening")
            ax.legend(fontsize=8, loc="upper left" if col == 0 else "lower left")
        ax.plot([0.0], [0.0], "s", color="tab:blue", ms=6)
        ax.set_aspect("equal")
        ax.set_xlim(-5, 110)
        ax.set_ylim(-5, 75) if col == 0 else ax.set_ylim(-75, 5)
        ax.set_title("centreline and joints 1..5 while bending (labels: steps)")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")

    fig.suptitle("CDMSense digital twin: one bend/straighten cycle per direction "
                 f"(seed {params.seed}, pretension {params.pretension})")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)

    print(f"wrote {args.out}")
    print(f"ADC noise per sample (std, LSB): L {noise[:, 0].std():.2f}, R {noise[:, 1].std():.2f}")
    print(f"hysteresis width (deg): joint 1 {width(a_bend.joint1_deg, a_back.joint1_deg):.2f}, "
          f"joint 5 {width(a_bend.joint5_deg, a_back.joint5_deg):.2f}, "
          f"tip {width(a_bend.tip_deg, a_back.tip_deg):.2f}")
    print(f"E_L range (mm): {min(a_bend.el_mm + b_bend.el_mm):.2f} .. "
          f"{max(a_bend.el_mm + b_bend.el_mm):.2f}; "
          f"E_R range (mm): {min(a_bend.er_mm + b_bend.er_mm):.2f} .. "
          f"{max(a_bend.er_mm + b_bend.er_mm):.2f}")
    print(f"R_L (ADC) flat {a_bend.rl[0]:.1f}, at +90° {a_bend.rl[-1]:.1f}, "
          f"at -90° {b_bend.rl[-1]:.1f}; R_R at +90° {a_bend.rr[-1]:.1f}, "
          f"at -90° {b_bend.rr[-1]:.1f}")
    print(f"R_L hysteresis (ADC): {width(a_bend.rl, a_back.rl):.1f}")


if __name__ == "__main__":
    main()
