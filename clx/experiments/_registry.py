"""Names under which systems, trajectories and controllers are selected in configs.

Built-ins register themselves here; a user's own system comes from a Python file
(``system: {module: path/to/file.py, name: make_arm}``), where ``name`` is a class or a
factory returning an ``AbstractSystem``.
"""

import contextlib
import importlib.util
import pathlib
import signal
import sys
import threading
from collections.abc import Mapping

from ..systems._arms import ThreeLinkPlanar, TwoLinkPlanar, TwoLinkVertical
from ..controllers._baselines import ICL, AccelCL, NoCL, SlotineLi
from ..controllers._controller import AbstractController
from ..controllers._paper_laws import FSFB, OFBComposite, OFBGradient
from ..systems._system import AbstractSystem
from ..trajectories._trajectory import AbstractTrajectory, MultiSine, SinusoidRamp
from ..simulation._user_check import UserCodeError, check_user_controller, check_user_trajectory, error_text

SYSTEMS: dict[str, type[AbstractSystem]] = {
    "two_link_planar": TwoLinkPlanar,
    "two_link_vertical": TwoLinkVertical,
    "three_link_planar": ThreeLinkPlanar,
}
TRAJECTORIES: dict[str, type[AbstractTrajectory]] = {"sinusoid_ramp": SinusoidRamp, "multi_sine": MultiSine}
CONTROLLERS: dict[str, type[AbstractController]] = {
    "fsfb": FSFB,
    "ofb_gradient": OFBGradient,
    "ofb_composite": OFBComposite,
    # Baselines (SPEC section 6). slotine_li and icl need model=<the plant's system> (structure
    # only, theta ignored): see their class attribute ``needs_model``.
    "no_cl": NoCL,
    "slotine_li": SlotineLi,
    "icl": ICL,
    "accel_cl": AccelCL,  # measured acceleration and raw torque; with an online recording policy
}
# Default desired trajectory (name, keyword arguments) of each system; it must satisfy Assumption 1.
DEFAULT_TRAJECTORY: dict[str, tuple[str, dict]] = {
    "two_link_planar": ("sinusoid_ramp", {}),
    # Joint frequencies differ so the stack [0.5, 5] s identifies every parameter (lambda_min > 0).
    "two_link_vertical": ("sinusoid_ramp", {"amplitude": (1.2, 1.5), "frequency": (1.0, 1.7)}),
    "three_link_planar": ("sinusoid_ramp", {"amplitude": (1.0, 1.2, 1.5), "frequency": (1.0, 1.5, 2.0)}),
}


def register(table: dict, name: str, obj) -> None:
    if name in table and table[name] is not obj:
        raise ValueError(f"name {name!r} is already registered for {table[name]!r}")
    table[name] = obj


IMPORT_TIMEOUT_S = 120.0  # a user file that has not finished importing by then waits for something


class _TimedOut(BaseException):
    pass


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise ``_TimedOut`` in this thread after ``seconds`` (the main thread only: signals)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def alarm(signum, frame):
        raise _TimedOut

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def load_from_file(path: str | pathlib.Path, name: str):
    """Import attribute ``name`` from the Python file at ``path`` (which runs it: a user file is
    code). An import that calls ``sys.exit`` or takes over ``IMPORT_TIMEOUT_S`` is a ValueError."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"module file {str(path)!r} does not exist" if not path.exists() else
                         f"module file {str(path)!r} is not a regular file")
    module_name = f"clx_user_{path.stem}_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    try:
        with _time_limit(IMPORT_TIMEOUT_S):
            spec.loader.exec_module(module)
    except _TimedOut:
        sys.modules.pop(module_name, None)
        raise ValueError(f"importing {str(path)!r} did not finish within {IMPORT_TIMEOUT_S:g} s (does the file wait "
                         "for something when imported?)") from None
    except SystemExit as err:
        sys.modules.pop(module_name, None)
        raise ValueError(f"{str(path)!r} called sys.exit({err.code!r}) while being imported") from None
    if not hasattr(module, name):
        public = sorted(k for k in vars(module) if not k.startswith("_"))
        raise ValueError(f"{str(path)!r} defines no {name!r}; it defines {public}")
    return getattr(module, name)


def system_factory(name: str | None = None, module: str | None = None):
    """The class or factory of a built-in system by name, or ``name`` loaded from the file ``module``."""
    if module is not None:
        return load_from_file(module, name or "make_system")
    if name not in SYSTEMS:
        raise ValueError(f"unknown system {name!r}; known: {sorted(SYSTEMS)}")
    return SYSTEMS[name]


def make_system(name: str | None = None, module: str | None = None, **kwargs) -> AbstractSystem:
    """A built-in system by name, or ``name`` loaded from the file ``module``; ``kwargs`` go to it."""
    system = system_factory(name, module)(**kwargs)
    if not isinstance(system, AbstractSystem):
        raise ValueError(f"{name!r} returned {type(system).__name__}, not an AbstractSystem")
    return system


def load_user_controller(module, name: str, gains: Mapping | None, system, trajectory, *, sampled=()) -> AbstractController:
    """``check_user_controller`` of attribute ``name`` of the Python file ``module``."""
    obj = _load(module, name)
    return check_user_controller(obj, gains, system, trajectory, sampled=sampled, source=f"{module}:{name}")


def load_user_trajectory(module, name: str, params: Mapping | None, system, *, sampled=()) -> AbstractTrajectory:
    """``check_user_trajectory`` of attribute ``name`` of the Python file ``module``."""
    obj = _load(module, name)
    return check_user_trajectory(obj, params, system, sampled=sampled, source=f"{module}:{name}")


def _load(module, name: str):
    """Attribute ``name`` of the Python file ``module``; a missing file or name is a ValueError
    naming it, a file that fails to import a ``UserCodeError``."""
    try:
        return load_from_file(module, name)
    except ValueError:
        raise
    except Exception as err:
        raise UserCodeError(str(module), f"importing it failed: {error_text(err)}") from err
