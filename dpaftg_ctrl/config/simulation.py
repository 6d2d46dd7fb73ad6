"""Settings of the simulated world (only for cells whose devices are of type ``pybullet``).

The workpiece is the paper's magnet fixture: a compliant sheet held on a rigid substrate by magnets spaced
evenly along its perimeter. ``bonds``, ``sheet`` and ``jitter`` are the cell's defaults; a workpiece file
(``configs/workpieces/*.yaml``) may override any of them for its own geometry.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, NonNegativeFloat, model_validator

from dpaftg_ctrl.config.base import PositiveFloat, StrictModel, Vec3

__all__ = ["BondConfig", "JitterConfig", "SheetConfig", "SimulationConfig", "WorkpieceFileConfig"]


class BondConfig(StrictModel):
    """Magnet bonds. Each bond's strength (N of pull-off tension) is drawn per episode and stays hidden.

    strength_i = mean * (1 + spatial_variation * field(s_i)) * lognormal(spread), ``field`` a smooth random
    function of the arc position s_i along the perimeter (two random harmonics, amplitude 1).
    A bond also accumulates fatigue damage under a fluctuating load (an oscillating chisel): each newton of
    load change above ``fatigue_threshold`` of its strength lowers its remaining strength by
    ``fatigue_rate`` newtons, down to ``fatigue_floor`` of the drawn strength.
    """

    count: int = Field(16, ge=3, le=64, description="magnets, evenly spaced along the perimeter")
    strength_mean: PositiveFloat = Field(9.0, description="mean pull-off strength (N)")
    strength_spread: float = Field(0.25, ge=0, le=1.5, description="log-normal sigma of the per-bond factor")
    spatial_variation: float = Field(0.3, ge=0, le=0.9, description="amplitude of the smooth spatial field")
    strength_min: PositiveFloat = Field(2.0, description="no bond is weaker (N)")
    shear_factor: float = Field(0.3, ge=0, le=2, description="share of the shear load counted as tension")
    inset: PositiveFloat = Field(0.008, description="magnet centre inside the sheet edge (m)")
    fatigue_rate: float = Field(0.08, ge=0, description="strength lost per newton of load fluctuation")
    fatigue_threshold: float = Field(0.3, ge=0, le=1, description="load share of strength that fatigues")
    fatigue_floor: float = Field(0.35, gt=0, le=1, description="fatigue never lowers below this share")


class SheetConfig(StrictModel):
    """The compliant sheet: a centre plate plus one hinged flap per magnet, with explicit spring torques."""

    thickness: PositiveFloat = Field(0.001, description="rendered thickness (m)")
    collision_thickness: PositiveFloat = Field(0.002, description="collision thickness (m)")
    density: PositiveFloat = Field(2700.0, description="kg/m^3 (aluminium)")
    flap_width: PositiveFloat = Field(0.025, description="flap depth from the edge to its hinge (m)")
    standoff: PositiveFloat = Field(0.0015, description="gap between substrate and sheet on the magnets (m)")
    hinge_stiffness: PositiveFloat = Field(8.0, description="k of each flap hinge (N m/rad)")
    hinge_coupling: float = Field(2.0, ge=0, description="kc coupling neighbour flaps (N m/rad)")
    hinge_damping: PositiveFloat = Field(0.005, description="c of each flap hinge (N m s/rad)")
    hinge_inertia_scale: PositiveFloat = Field(10.0, description="flap inertia multiplier (stability)")
    friction: PositiveFloat = Field(0.4, description="lateral friction of the sheet")
    release_curl: float = Field(0.45, ge=0, le=1.2, description="rest angle a flap springs up to once its "
                                "magnet lets go (rad): the curl pried into the edge")


class JitterConfig(StrictModel):
    """Per-episode randomisation of the workpiece (uniform in +-value)."""

    scale: float = Field(0.05, ge=0, lt=0.5, description="relative size change")
    xy: float = Field(0.01, ge=0, le=0.1, description="position change on the substrate (m)")
    yaw: float = Field(0.08, ge=0, le=3.2, description="rotation about the vertical (rad)")


class WorkpieceFileConfig(StrictModel):
    """A workpiece YAML file: a simple polygon in the sheet frame (m, centred near the origin).

    Every other key is optional and falls back to the cell's ``simulation`` section.
    """

    shape: str = Field("polygon", description="'polygon' or a built-in shape name")
    name: str | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    bonds: BondConfig | None = None
    sheet: SheetConfig | None = None
    jitter: JitterConfig | None = None


class DisturbanceConfig(StrictModel):
    """A random joint-position offset on every simulated arm, and a press of the chisel (both off by default).

    An Ornstein-Uhlenbeck process per joint, added (as its rate) to the velocity the arm tracks: what DART
    (Laskey et al. 2017) injects while demonstrating, so that the closed-loop expert shows how it recovers
    from the small drifts a learned policy will make. The recorded actions stay the expert's own. It is an
    offset, not a velocity noise: a velocity noise integrates into a random walk that the safety monitor
    (rightly) aborts as a tracking error; the offset stays within a few std of the command.
    """

    joint_offset_std: float = Field(0.0, ge=0.0, le=0.05, description="stationary std per joint (rad); 0: off")
    correlation_s: float = Field(0.5, gt=0.0, le=10.0, description="correlation time of the process (s)")
    window_s: tuple[NonNegativeFloat, PositiveFloat] | None = Field(
        None, description="[start, stop) of episode time (s) in which the joint offset moves; before it the "
        "offset is zero, after it held where it is (the expert then recovers from it); None: the whole episode. A "
        "learned policy's largest errors build up in the fast free-space approach, where a disturbance this "
        "large in contact would break the sheet")
    press_std: float = Field(
        0.0, ge=0.0, le=0.01, description="stationary std (m) of a push of the chisel toward the substrate: x "
        "of a scalar process along world -z (|x| with press_direction 'down'; orientation held), moving while "
        "the chisel tip is less than press_near_m above the surface and relaxing back elsewhere; 0: off. The "
        "learned policy's failure in contact is such a press (docs/learning.md, eighth round); this puts the "
        "force and the expert's answer to it in the demonstrations")
    press_near_m: PositiveFloat = Field(0.004, le=1.0, description="tip height (m) under which the press moves")
    press_direction: Literal["down", "both"] = Field(
        "both", description="'down': the depth is |x|, a push toward the substrate only; 'both': x, a push or a "
        "lift. With 'down' the expert's force admittance holds its target above the surface for the rest of a "
        "press, and a policy learned from that hovered 2-6 mm over the substrate (docs/learning.md, eighth round)")

    @model_validator(mode="after")
    def _window_ordered(self) -> DisturbanceConfig:
        if self.window_s is not None and self.window_s[1] <= self.window_s[0]:
            raise ValueError(f"window_s: stop ({self.window_s[1]}) must come after start ({self.window_s[0]})")
        return self


class SimulationConfig(StrictModel):
    physics_hz: PositiveFloat = Field(
        1020.0, description="physics step rate; a whole multiple of control_hz (1020 = 17 steps per 60 Hz tick)")
    gui: bool = False
    seed: int = 0
    workpiece: str = Field("square", description="a built-in shape name or a workpiece YAML file")
    substrate_center: Vec3 = Field((0.5, 0.0, 0.1), description="top-centre of the substrate (world, m)")
    substrate_size: tuple[PositiveFloat, PositiveFloat] = Field((0.4, 0.4), description="x, y extent (m)")
    bonds: BondConfig = Field(default_factory=BondConfig)
    sheet: SheetConfig = Field(default_factory=SheetConfig)
    jitter: JitterConfig = Field(default_factory=JitterConfig)
    solver_iterations: int = Field(20, ge=1, le=500)
    gouge_force: PositiveFloat = Field(25.0, description="chisel-substrate normal force counted as gouging (N)")
    gouge_depth: PositiveFloat = Field(0.0008, description="chisel tip below the substrate surface = gouge (m)")
    separated_height: PositiveFloat = Field(0.03, description="sheet centre lift that counts as separated (m)")
    render_cameras: bool = Field(True, description="False: cameras return a blank frame (fast conformance)")
    command_disturbance: DisturbanceConfig = Field(default_factory=DisturbanceConfig)
