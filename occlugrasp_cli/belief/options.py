"""The exploration cost's weights, limits and model choices (:class:`BeliefOptions`).

Time step and limits (the paper's exploration speed is 5 cm/s):

- one step lasts ``step_duration`` = 2 s, so the camera may travel ``camera_speed ·
  step_duration`` = 10 cm per step (50 cm over T = 5). This is a hard constraint on the camera
  centre's displacement ‖p(x_{t+1}) − p(x_t)‖, enforced by :meth:`ExplorationProblem.project`.
- per-step control box |u_j| ≤ f·v_j·Δt: a share f (``velocity_fraction``, 10 %) of the arm's
  URDF velocity limit v_j over one step (Panda: 0.435 rad per step for joints 1–4). Exploring at
  5 cm/s is slow; the box keeps joints from whirling while the camera centre stays put (the
  camera-step constraint does not see rotations about the camera centre). A box from the lever
  arm of each joint alone (10 cm / ‖∂p/∂q_j‖) was tried and dropped: coordinated motions, such
  as raising the camera while keeping it pointed at a region, need single joints to turn more
  than that while the camera still moves less than its step.
- joint limits ``joint_margin`` inside the URDF limits (the original clamped 1e-4 inside).
- the camera centre stays ``table_clearance`` above the table plane and ``box_clearance``
  outside every occluder box (hard constraints, checked by :meth:`ExplorationProblem.violation`);
  the cost carries a smooth penalty w·max(0, clearance + buffer − distance)² that starts
  ``clearance_buffer`` before the constraint, so an optimizer is pushed back before it gets there.


Occluders: by default (``occluders="boxes"``) every face of every occluder box hides what is
behind it, except that a box containing a region's mean hides it by its frontier face only (see
:meth:`Occluders.from_frontiers`). With the frontier faces alone (the paper's Π, option
``"frontiers"``) the optimizer learnt to look *under* a box's top face from the side — a view the
box's front blocks in reality: executed in the simulator, those kitchen plans saw 0 handle pixels
where the box model's plans saw 20 000–30 000.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from occlugrasp_cli import checks
from occlugrasp_cli.belief.errors import BeliefError
from occlugrasp_cli.belief.visibility import OCCLUDER_MODES, CentringTerm

__all__ = ["BeliefOptions"]


@dataclass(frozen=True)
class BeliefOptions:
    """Weights, limits and model choices of the exploration cost.

    Attributes:
        control_weight: α_u on Σ‖uₜ‖² [1/rad²] (original: 1e-4).
        trace_weight: β on Σ tr(Σᵐₜ₊₁) [1/m²] (original: 100).
        step_duration: Δt of one control step [s].
        camera_speed: largest camera speed [m/s] (paper: 5 cm/s); the camera centre moves at
            most camera_speed·step_duration per step.
        velocity_fraction: share f of each joint's URDF velocity limit the plan may use; the
            control box is f·v_j·step_duration.
        joint_margin: distance kept inside each joint limit [rad].
        table_clearance: least height of the camera centre above the table plane [m].
        box_clearance: least distance of the camera centre outside each occluder box [m].
        clearance_buffer: the penalty starts this much before each clearance constraint [m].
        penalty_weight: w of the squared clearance penalties [1/m²].
        occluders: ``"boxes"`` (all faces of each occluder box) or ``"frontiers"`` (frontier
            faces only, the paper's Π); see :meth:`Occluders.from_frontiers`.
        centring: the ρ term.
        smoothing: width of the log-sum-exp that replaces every max in the signed distance [m]
            (see :mod:`.visibility`); 0 for the exact max-of-planes value.
        final_slope: α at which costs are reported and compared [1/m] (the last stage of the
            SQP's continuation 1, 3, 9, 27, 81).
    """

    control_weight: float = 1e-4
    trace_weight: float = 100.0
    step_duration: float = 2.0
    camera_speed: float = 0.05
    velocity_fraction: float = 0.1
    joint_margin: float = 1e-4
    table_clearance: float = 0.05
    box_clearance: float = 0.03
    clearance_buffer: float = 0.02
    penalty_weight: float = 1e4
    occluders: str = "boxes"
    centring: CentringTerm = field(default_factory=CentringTerm)
    smoothing: float = 0.01
    final_slope: float = 81.0

    def __post_init__(self) -> None:
        weights = (
            "control_weight",
            "trace_weight",
            "joint_margin",
            "clearance_buffer",
            "penalty_weight",
            "smoothing",
        )
        for name in weights:
            checks.number(getattr(self, name), f"belief option {name}", BeliefError, ge=0)
        for name in ("step_duration", "camera_speed", "final_slope"):
            checks.number(getattr(self, name), f"belief option {name}", BeliefError, gt=0)
        for name in ("table_clearance", "box_clearance"):
            checks.number(getattr(self, name), f"belief option {name}", BeliefError)
        checks.number(self.velocity_fraction, "belief option velocity_fraction", BeliefError, gt=0, le=1)
        checks.choice(self.occluders, "belief option occluders", OCCLUDER_MODES, BeliefError)
        if not isinstance(self.centring, CentringTerm):
            raise BeliefError(
                f"belief option centring must be a CentringTerm, got {type(self.centring).__name__}"
            )

    @property
    def step_length(self) -> float:
        """Largest camera displacement per step [m]."""
        return self.camera_speed * self.step_duration
