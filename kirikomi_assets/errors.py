"""Exceptions raised by the library.

The library never prints and never exits; the CLI maps these to messages and exit codes:
``KirikomiError`` subclasses that describe bad input exit with 2. What does not stop the work is a
:class:`KirikomiWarning` (the CLI prints it on one line, a library caller filters it like any warning).
"""

from __future__ import annotations


class KirikomiError(Exception):
    """Base class of every error this package raises on purpose."""

    exit_code = 2

    def __init__(self, message: str = "", *, cli_hint: tuple[str, str] | None = None):
        """``cli_hint`` = (option, advice): the command line appends the advice when the command takes it."""
        super().__init__(message)
        self.cli_hint = cli_hint

    def with_advice(self) -> str:
        """The message with the ``cli_hint`` advice appended ("...; name the hair meshes with --hair NAME"), for
        a report or record that keeps it; the message alone where there is none."""
        return f"{self}; {self.cli_hint[1]}" if self.cli_hint else str(self)


class InputError(KirikomiError):
    """An input file is missing, unreadable, of an unknown format, or its content is unusable."""


class ParameterError(KirikomiError, ValueError):
    """A highlight, render or command parameter is out of range or inconsistent."""


class CameraError(ParameterError):
    """A camera cannot see the head as the method needs (at the head, zero up vector, ...)."""


class DetectionError(KirikomiError):
    """The head or the hair could not be found on a character."""


class NoHairError(DetectionError):
    """No part of a character is hair (by its names, the options and its geometry): what the studio opens anyway,
    for the hair to be marked by hand."""


class DependencyError(KirikomiError):
    """An optional dependency needed for the requested work is not installed."""


class KirikomiWarning(UserWarning):
    """Something in an input a user should know about that did not stop the work."""
