"""Every choice of the OCP as an enum: a value outside one fails at once, naming the allowed values (`choose`).

The members are strings (`enum.StrEnum`), so ``Mode.FIXED == "fixed"`` and they are written to TOML, JSON and
CSV as their values.  This module imports nothing heavy: the command line's parser reads its choices from here.
"""

from __future__ import annotations

from enum import StrEnum
from typing import TypeVar

E = TypeVar("E", bound=StrEnum)


class Mode(StrEnum):
    """How the admission enters a whole-horizon solve (`ocp.transcription.transcribe`)."""
    RELAXED = "relaxed"          # a in [0, 1] is a decision variable
    FIXED = "fixed"              # a is data of each solve


class Information(StrEnum):
    """The target path the OCP's FIM is evaluated on (`ocp.transcription.target_path`)."""
    CLAIRVOYANT = "clairvoyant"  # the realised true path
    NOMINAL = "nominal"          # the prior-mean path


class Hessian(StrEnum):
    """Ipopt's ``hessian_approximation`` (`ocp.transcription.OCPOptions.hessian`)."""
    EXACT = "exact"
    LIMITED_MEMORY = "limited-memory"


class RelaxedFlow(StrEnum):
    """How the WPT flow enters the batteries in relaxed mode (`ocp.transcription.OCPOptions.relaxed_flow`)."""
    PRODUCT = "product"
    LINEAR = "linear"


class CovScale(StrEnum):
    """The covariance scale D_t of the lifting (`ocp.transcription.OCPOptions.cov_scale`)."""
    NOMINAL = "nominal"
    WARM_START = "warm-start"


def choose(kind: type[E], value, name: str) -> E:
    """`value` as a member of `kind`; ValueError naming `name` and the allowed values if it is none of them."""
    try:
        return kind(value)
    except ValueError:
        raise ValueError(f"{name} = {value!r}: allowed one of {', '.join(m.value for m in kind)}") from None
