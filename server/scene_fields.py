"""The scene's numeric fields: text boxes whose typed text the server parses.

Viser's number input (Mantine's NumberInput) drops letters in the browser and sends nothing
for an empty or partial box, so "abc" left an empty box while the old value stayed in use,
and the server never heard of it. These fields are text inputs instead, inside label-less
viser forms: what is typed is a draft, kept in the page that types it, until Enter or
leaving the box commits it (``server/web/scene_inputs.js`` then sends the drafts and the
form's submit, in order). The commit carries the texts: each box's text is taken from its
update as it arrives (:attr:`NumberField.received`) and the submit hands them on
(:func:`read_commit`), so a write-back on the scene's thread meanwhile cannot replace
them. The server parses the texts here (is it a number, in the field's units), the
scenario's own validation (``ScenarioSpec``, the CLI's and the API's) judges the value,
and the box is written back with the value in use: the new one, or the old one with a
message naming the field and the reason, or "nothing to commit" when nothing changes.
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
    received: str | None = None
    """The text a page's commit sent for this box, until its form's submit takes it."""

    def show(self, si_value: float | int) -> None:
        """Write the value in use into the box (on every page)."""
        self.in_use = si_value
        value = self.from_si(si_value)
        self.shown = str(int(value)) if self.integer else format_number(value, self.decimals)
        self.handle.value = self.shown

    def take_text(self) -> str:
        """The text this box's commit carries: the one its page sent (taken), else what the
        box holds (a page sends no update for a box showing the value in use)."""
        text, self.received = self.received, None
        return self.handle.value if text is None else text

    def parse(self, text: str) -> float | int:
        """``text``'s number in the box's units; raises :class:`FieldError`."""
        try:
            return parse_number(text, integer=self.integer)
        except ValueError as exc:
            raise FieldError(self.label, text, str(exc)) from None

    def si_of(self, text: str) -> float | int:
        """``text`` as the scenario's SI value (exactly the value in use if the box shows
        it); raises :class:`FieldError`."""
        if text.strip() == self.shown:
            return self.in_use
        value = self.parse(text)
        return int(value) if self.integer else self.to_si(value)

    def typed_used(self) -> float | int:
        """The value in use as the box shows it (what the server last wrote)."""
        return parse_number(self.shown, integer=self.integer)

    def used(self) -> float | int:
        """The value in use, SI."""
        return self.in_use

    def si(self) -> float | int:
        """The draft as the scenario's SI value (the value in use, exact, while the box
        shows it); raises :class:`FieldError`."""
        return self.si_of(self.handle.value)


@dataclass(frozen=True)
class Commit:
    """What a form's commit asks: ``values`` (SI, one a field) and ``asked`` (the texts that
    differ from the value in use, named by their fields); ``values`` is None when nothing
    changes, and ``note`` then says so."""

    values: list[float | int] | None
    asked: str = ""
    note: str = ""


def read_commit(fields: list[NumberField], texts: list[str]) -> Commit:
    """Read a form's committed ``texts`` (one a field); raises :class:`FieldError` for a
    text that is not a number of its field's kind."""
    changed = [(f, t.strip()) for f, t in zip(fields, texts, strict=True) if t.strip() != f.shown]
    in_use = ", ".join(f"**{f.label}** {f.shown}" for f in fields)
    nothing = Commit(None, note=f"nothing to commit: {in_use} in use")
    if not changed:
        return nothing
    typed = [f.parse(t) for f, t in changed]
    if all(v == f.typed_used() for v, (f, _) in zip(typed, changed, strict=True)):
        return nothing  # '202.0' for 202: the same number
    values = [f.si_of(t) for f, t in zip(fields, texts, strict=True)]
    return Commit(values, asked=", ".join(f"**{f.label}** {t!r}" for f, t in changed) + " → ")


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
