"""Exceptions that the command line turns into a one-line message and a non-zero exit."""


class OmmMagnetsError(Exception):
    """Base class: the message says what is wrong and what to change."""


class InputError(OmmMagnetsError, ValueError):
    """A parameter is outside its allowed range; the message names the parameter and the range."""


class SimulationDiverged(OmmMagnetsError, RuntimeError):
    """The integration blew up; frames written before the failure are kept."""


def require(condition: bool, parameter: str, allowed: str, value) -> None:
    """Raise :class:`InputError` naming ``parameter`` and its allowed range unless ``condition`` holds."""
    if not condition:
        raise InputError(f"{parameter} must be {allowed}, got {value!r}")
