"""The methods a config names, and their labels: plain Python, so the command-line check can read them before torch
is imported. ``"<base>[:<tag>][@<rate>]"`` (:class:`MethodName`)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "REGISTRY",
    "Method",
    "GATED_NOVELTY",
    "GATE_OPTIONS",
    "LABELS",
    "METHODS",
    "MMDIL_METHODS",
    "MethodName",
    "RISK_OPTIONS",
    "ROBOT_GATED",
    "method_label",
]


@dataclass(frozen=True)
class Method:
    """One entry of :data:`REGISTRY`: how results name the method (``label``), the loop it builds (``loop``:
    ``"mmdil"`` -> ``MMDIL`` with ``variant``, ``"gated"`` -> ``RobotGatedDAgger`` with ``novelty``, ``"hgdagger"``,
    ``"dagger"``, ``"bc"``), whether it takes a target query rate (``robot_gated``: ``<method>@<r>``), and for
    ``ensemble_policy`` the learner wrapped in an ``EnsembleLearner`` of 5 whose mean is the policy and whose
    members' variance is the gate's novelty (ThriftyDAgger's design: one training per iteration)."""

    label: str
    loop: str
    robot_gated: bool = False
    novelty: str | None = None
    variant: str | None = None
    ensemble_policy: bool = False


#: every method a config can name, in the order results list them; the tables below are views of it
REGISTRY: dict[str, Method] = {
    "mmdil": Method("MMD-IL (default)", "mmdil", robot_gated=True, variant="default"),
    "mmdil_paper": Method("MMD-IL (paper)", "mmdil", variant="paper"),
    "hgdagger": Method("HG-DAgger", "hgdagger"),
    "dagger": Method("DAgger", "dagger"),
    "bc": Method("BC", "bc"),
    "gated_mmd": Method("MMD gate, one learner", "gated", robot_gated=True, novelty="mmd"),
    "gated_ensemble": Method("ensemble gate, one learner", "gated", robot_gated=True, novelty="ensemble"),
    "gated_ensemble_policy": Method(
        "ensemble gate, ensemble policy", "gated", robot_gated=True, novelty="ensemble", ensemble_policy=True
    ),
    "gated_knn": Method("k-NN gate, one learner", "gated", robot_gated=True, novelty="knn"),
}
METHODS = tuple(REGISTRY)
LABELS = {name: m.label for name, m in REGISTRY.items()}
#: the robot-gated methods: they take a target query rate, ``<method>@<r>`` (e.g. ``mmdil@0.2``)
ROBOT_GATED = tuple(name for name, m in REGISTRY.items() if m.robot_gated)
#: the robot-gated peers (``RobotGatedDAgger``) and the novelty each uses
GATED_NOVELTY = {name: m.novelty for name, m in REGISTRY.items() if m.loop == "gated"}
#: the MMD-IL variants (``MMDIL``; ``"mmdil:<tag>"`` is an ablation of the default)
MMDIL_METHODS = tuple(name for name, m in REGISTRY.items() if m.loop == "mmdil")
#: the options a robot-gated method's gate takes from ``gate_options`` (``MMDIL`` / ``RobotGatedDAgger`` arguments)
GATE_OPTIONS = ("always_ask_novel", "hold", "risk_rate", "risk_horizon")
#: of those, the risk gate's (``RobotGatedDAgger`` only): a ``FailureRisk`` on the env's flags (:func:`make_risk`)
RISK_OPTIONS = ("risk_rate", "risk_horizon")


@dataclass(frozen=True)
class MethodName:
    """A method as configs and result rows name it, parsed once: ``"<base>[:<tag>][@<rate>]"``.

    ``base``: one of ``METHODS``; ``tag``: a variant of a robot-gated method (``"mmdil:<tag>"``: an ablation of
    the default MMD-IL's mixture, ``mmdil_options``; any robot-gated method: its gate's ``gate_options``, e.g.
    ``"gated_ensemble:hold3@0.2"``); ``rate``: a target query rate as written (``"mmdil@0.2"``; robot-gated methods only, 0 < r <= 1).
    ``str(MethodName.parse(m)) == m``; :func:`method_label` gives the name to show.
    """

    base: str
    tag: str | None = None
    rate: str | None = None

    @classmethod
    def parse(cls, method: str) -> "MethodName":
        name, at, rate = method.partition("@") if isinstance(method, str) else (None, "", "")
        base, colon, tag = name.partition(":") if name is not None else (None, "", "")
        if base not in METHODS or (colon and (base not in ROBOT_GATED or not tag)):
            raise ValueError(
                f"method must be one of {METHODS} (or '<method>:<tag>' and '<method>@<rate>' for {ROBOT_GATED}), "
                f"got {method!r}"
            )
        if rate:
            try:
                r = float(rate)
            except ValueError:
                r = float("nan")
            if base not in ROBOT_GATED or not 0 < r <= 1:
                raise ValueError(f"method {method!r}: a query rate '@r' (0 < r <= 1) is for {ROBOT_GATED} only")
        return cls(base, tag if colon else None, rate if at else None)

    def __str__(self) -> str:
        name = self.base + (f":{self.tag}" if self.tag is not None else "")
        return name + (f"@{self.rate}" if self.rate is not None else "")

    def at(self, query_rate) -> "MethodName":
        """The method at the target query rate ``query_rate`` (a number, 0 < r <= 1; robot-gated methods only)."""
        if isinstance(query_rate, bool) or not isinstance(query_rate, (int, float)) or not 0 < query_rate <= 1:
            raise ValueError(f"query_rate must be a number in (0, 1] (a fraction of the steps), got {query_rate!r}")
        if self.base not in ROBOT_GATED:
            raise ValueError(f"query_rate is for the robot-gated methods {ROBOT_GATED}; {self.base!r} is not one")
        if self.rate is not None:
            raise ValueError(f"method {str(self)!r} names its rate already; give query_rate or '@r', not both")
        return MethodName(self.base, self.tag, str(query_rate))

    @property
    def without_rate(self) -> "MethodName":
        """The method at a fixed alpha: ``"mmdil:tag@0.2"`` -> ``"mmdil:tag"``."""
        return MethodName(self.base, self.tag) if self.rate is not None else self

    @property
    def query_rate(self) -> float | None:
        """The target query rate (None: the fixed ``alpha``)."""
        return float(self.rate) if self.rate else None

    @property
    def is_mmdil(self) -> bool:
        return self.base in MMDIL_METHODS

    @property
    def has_alpha(self) -> bool:
        """Whether the method gates on a query threshold (MMD-IL and the robot-gated peers)."""
        return self.is_mmdil or self.base in GATED_NOVELTY


def method_label(method: str) -> str:
    """``"mmdil@0.2"`` -> ``"MMD-IL (default) @ r=0.2"``, ``"mmdil:hold@0.2"`` -> ``"MMD-IL (default) [hold] @ r=0.2"``
    (a name that is no method, e.g. ``"oracle"``, as it is)."""
    try:
        name = MethodName.parse(method)
    except ValueError:
        return LABELS.get(method, method)
    label = LABELS.get(name.base, name.base)
    if name.tag is not None:  # a variant (an MMD-IL ablation, a gate's options) beside its method's label
        label = f"{label} [{name.tag}]"
    return f"{label} @ r={name.rate}" if name.rate else label
