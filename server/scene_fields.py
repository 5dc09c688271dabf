"""The scene's numeric fields: text boxes whose typed text the server parses.

Viser's number input (Mantine's NumberInput) drops letters in the browser and sends nothing
for an empty or partial box, so "abc" left an empty box while the old value stayed in use,
and the server never heard of it. These fields are text inputs instead, inside label-less
viser forms: what is typed is a draft, kept in the page that types it, until Enter or
leaving the box commits it (``server/web/scene_inputs.js`` then hands the draft to viser and
submits the form). The server parses the draft here (is it a
number, in the field's units), the scenario's own validation (``ScenarioSpec``, the CLI's
and the API's) judges the value, and the box is written back with the value in use:
the new one, or the old one with a message naming the field and the reason.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass

import viser

_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_MINUS = str.maketrans({"\u2212": "-", "\u2013": "-"})  # a typed or pasted minus sign


class FieldError(ValueError):
    """A draft that is not a number of the field's kind; ``reason`` says why."""

    def __init__(self, label: str, text: str, reason: str):
        self.label = label
        self.text = text
        self.reason = reason
        super().__init__(f"{label}: {reason}")


def parse_number(text: str, *, integer: bool = False) -> float | int:
    """The number a person typed: a decimal with an optional exponent, finite; ``integer``:
    a whole number. Raises ``ValueError`` with the reason (the typed text quoted)."""
    shown = text.strip()
    t = shown.translate(_MINUS).replace(" ", "")
    if not t:
        raise ValueError("the box is empty: type a number")
    quoted = repr(shown) if len(shown) <= 24 else repr(shown[:23] + "…")
    if not _NUMBER.match(t):
        raise ValueError(f"{quoted} is not a number")
    value = float(t)
    if not math.isfinite(value):
        raise ValueError(f"{quoted} is not a finite number")
    if not integer:
        return value
    if re.match(r"^[+-]?\d+$", t):
        return int(t)  # exact, past 2**53 too (seeds are 64-bit)
    if value != math.floor(value):
        raise ValueError(f"{quoted} is not a whole number")
    return int(value)


def format_number(value: float, decimals: int) -> str:
    """A value as the box shows it: at most ``decimals`` places, no trailing zeros, no
    binary noise (0.1 + 0.2 shows as 0.3), no '-0'."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    text = f"{round(float(value), decimals):.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


@dataclass
class NumberField:
    """One numeric text box: ``label`` says the unit, ``to_si``/``from_si`` convert between
    what the box shows and the scenario's SI value, ``decimals`` how precisely it shows."""

    handle: viser.GuiTextHandle
    label: str
    decimals: int
    to_si: Callable[[float], float] = float
    from_si: Callable[[float], float] = float
    integer: bool = False
    shown: str = ""
    """The text the server last wrote (the value in use); a differing box is a draft."""
    in_use: float | int = 0.0
    """The value in use, SI, exactly (the box shows it rounded)."""

    def show(self, si_value: float | int) -> None:
        """Write the value in use into the box (on every page)."""
        self.in_use = si_value
        value = self.from_si(si_value)
        self.shown = str(int(value)) if self.integer else format_number(value, self.decimals)
        self.handle.value = self.shown

    @property
    def draft(self) -> str:
        return self.handle.value

    @property
    def edited(self) -> bool:
        """The box holds something other than the value in use."""
        return self.handle.value.strip() != self.shown

    def typed(self) -> float | int:
        """The draft's number in the box's units; raises :class:`FieldError`."""
        try:
            return parse_number(self.handle.value, integer=self.integer)
        except ValueError as exc:
            raise FieldError(self.label, self.handle.value, str(exc)) from None

    def typed_used(self) -> float | int:
        """The value in use as the box shows it (what the server last wrote)."""
        return parse_number(self.shown, integer=self.integer)

    def used(self) -> float | int:
        """The value in use, SI."""
        return self.in_use

    def si(self) -> float | int:
        """The draft as the scenario's SI value (the value in use, exact, while the box
        shows it); raises :class:`FieldError`."""
        if not self.edited:
            return self.in_use
        value = self.typed()
        return int(value) if self.integer else self.to_si(value)


def add_number_field(
    gui: viser.GuiApi,
    label: str,
    value: float,
    *,
    decimals: int = 3,
    to_si: Callable[[float], float] = float,
    from_si: Callable[[float], float] = float,
    integer: bool = False,
    hint: str | None = None,
) -> NumberField:
    """A numeric text box showing ``value`` (SI)."""
    handle = gui.add_text(label, "", hint=hint)
    field = NumberField(handle, label, decimals, to_si, from_si, integer)
    field.show(value)
    return field
