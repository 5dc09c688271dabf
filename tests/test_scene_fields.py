"""Numeric fields show the value in use, on every open page (issue 11, item 3).

Viser's number boxes dropped letters in the browser: "abc" left an empty box, the old value
stayed in use and the server never heard of it. The scene's numeric fields are text boxes
the server parses: two pages are open, one types into *Mass (g)*; after Enter (or leaving
the box) both pages show the mass in use, and the message names the field and the reason,
while the server's scenario is unchanged; a valid mass re-plans and both boxes show it.

A slider's own number box (viser's, beside the track) emptied itself on letters while the
slider kept its value, and sent each keystroke that parsed ("0" of "0.7"). Its keystrokes
are a draft now (server/web/scene_inputs.js): letters revert to the value in use with a note, and
a valid number is sent once, on Enter, and shown on every page.
"""

from __future__ import annotations

import re

import pytest
from scene_support import gui_input, open_page, scene_fixture, settled, state, type_into

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]

SCENARIO = "square-prism-offset-high-friction"
LABEL = "Mass (g)"

fields_scene = scene_fixture(SCENARIO, "fields")


def box_shows(page, label: str, text: str, timeout: float = 20_000) -> None:
    """The page's box labelled ``label`` holds exactly ``text``."""
    page.wait_for_function(
        "([el, v]) => el.value === v",
        arg=[gui_input(page, label).element_handle(), text],
        timeout=timeout,
    )


def two_pages(browser, server, label: str, shown: str):
    """An editor and a watcher on the scene, both showing ``shown`` in ``label``'s box."""
    url = server.url + "/scene/"
    pages = open_page(browser, url, 1280, 800), open_page(browser, url, 1280, 800)
    for page in pages:
        box_shows(page, label, shown)
    return pages


def retype(box, text: str, delay: float) -> None:
    """Select what the box holds and type ``text`` over it key by key."""
    box.click()
    box.press("Control+a")
    box.press_sequentially(text, delay=delay)


def says(page, pattern: str, timeout: float = 20_000) -> None:
    page.get_by_text(re.compile(pattern)).first.wait_for(timeout=timeout)


def test_typed_values_revert_or_replan_on_every_page(browser, fields_scene):
    server = fields_scene
    st = settled(server, 0)
    used = st["scenario"]["mass"]
    shown = f"{used * 1e3:g}"  # 202 g: shown as '202'
    editor, watcher = two_pages(browser, server, LABEL, shown)

    refusals = [
        ("abc", r"'abc' is not a number"),
        ("", r"the box is empty"),
        ("1e400", r"'1e400' is not a finite number"),
        ("-5", r"'-5' → `?object\.mass`?: must be >= 0\.0001 kg"),
    ]
    for typed, why in refusals:
        type_into(editor, LABEL, typed)  # and Enter
        for page in (editor, watcher):
            says(page, rf"change refused.*Mass \(g\).*{why}")
            box_shows(page, LABEL, shown)
        now = state(server)
        assert now["scenario"]["mass"] == used and now["job"] == st["job"], typed

    # Leaving the box commits too (no Enter): refused, both pages show the mass in use.
    box = gui_input(editor, LABEL)
    box.fill("12x")
    assert state(server)["scenario"]["mass"] == used  # a draft is not used
    box.press("Tab")
    for page in (editor, watcher):
        says(page, r"change refused.*Mass \(g\).*'12x' is not a number")
        box_shows(page, LABEL, shown)

    # A valid mass is used: re-planned, both boxes show it, the message goes.
    type_into(editor, LABEL, "190.50")
    planned = settled(server, st["job"])
    assert planned["scenario"]["mass"] == pytest.approx(0.1905)
    for page in (editor, watcher):
        box_shows(page, LABEL, "190.5")
        page.get_by_text(re.compile("change refused")).wait_for(state="detached", timeout=20_000)
    editor.close()
    watcher.close()


FRICTION = "Finger friction μ"


def test_a_sliders_number_box_shows_the_value_in_use_on_every_page(browser, fields_scene):
    server = fields_scene
    st = settled(server, state(server)["job"] - 1)
    used = st["scenario"]["finger_friction"]
    shown = f"{used:g}"
    editor, watcher = two_pages(browser, server, FRICTION, shown)

    box = gui_input(editor, FRICTION)
    retype(box, "abc", delay=50)
    box.press("Tab")  # leaving the box commits the draft: refused
    for page in (editor, watcher):
        box_shows(page, FRICTION, shown)
    says(editor, rf"{FRICTION}: \"abc\" is not a number; {shown} is in use")
    now = state(server)
    assert now["scenario"]["finger_friction"] == used and now["job"] == st["job"]

    # Typed key by key, "0.7" is a draft ("0" is not sent on its way); Enter sends it once.
    retype(box, "0.7", delay=250)
    now = state(server)
    assert now["scenario"]["finger_friction"] == used and now["job"] == st["job"]
    box.press("Enter")
    planned = settled(server, st["job"])
    assert planned["scenario"]["finger_friction"] == pytest.approx(0.7)
    assert planned["job"] == st["job"] + 1
    for page in (editor, watcher):
        box_shows(page, FRICTION, "0.7")
    assert editor.get_by_text(re.compile("is in use")).count() == 0  # the note went
    editor.close()
    watcher.close()


def test_a_draft_stays_in_its_page_until_committed(browser, fields_scene):
    """What one page types is its own until Enter: the other page keeps showing the value
    in use (viser shares a text box's value with every page, so it showed each keystroke),
    and a refusal in another group, which writes the values in use back, leaves the draft
    alone. Enter then uses it on both pages."""
    server = fields_scene
    st = settled(server, state(server)["job"] - 1)
    used = f"{st['scenario']['mass'] * 1e3:g}"
    editor, watcher = two_pages(browser, server, LABEL, used)

    box = gui_input(editor, LABEL)
    retype(box, "150", delay=100)
    editor.wait_for_timeout(1000)  # long past viser's 50 ms send interval
    assert gui_input(watcher, LABEL).input_value() == used
    assert state(server)["scenario"]["mass"] == st["scenario"]["mass"]

    goal_x = gui_input(watcher, "Goal x (mm)").input_value()
    type_into(watcher, "Goal x (mm)", "abc")
    for page in (editor, watcher):
        says(page, r"change refused.*Goal x \(mm\).*'abc' is not a number")
        box_shows(page, "Goal x (mm)", goal_x)
    assert box.input_value() == "150"  # the editor's draft survived the write-back

    box.press("Enter")
    planned = settled(server, st["job"])
    assert planned["scenario"]["mass"] == pytest.approx(0.150)
    for page in (editor, watcher):
        box_shows(page, LABEL, "150")
    editor.close()
    watcher.close()


def block_main_thread(page, ms: int) -> None:
    """Keep the page's main thread busy for ``ms`` (a loaded machine's slow frame): timers
    that came due meanwhile then fire back to back."""
    page.evaluate("ms => { const t = performance.now(); while (performance.now() - t < ms); }", ms)


def test_a_commit_carries_its_text_on_a_busy_page(browser, fields_scene):
    """Enter commits what the boxes hold even when the page stalls right after it: both
    goal boxes typed, Enter, then 400 ms of a busy main thread. (The drafts were handed to
    viser by timers 80 ms apart, and viser sends only the newest message per 50 ms: timers
    firing back to back let the form's submit replace Goal z's update, the server saw no
    draft for it, and Goal z's text was lost without a word.)"""
    server = fields_scene
    st = settled(server, state(server)["job"] - 1)
    page = open_page(browser, server.url + "/scene/", 1280, 800)
    box_shows(page, "Goal z (mm)", f"{st['scenario']['goal'][1] * 1e3:g}")
    gui_input(page, "Goal x (mm)").fill("15")
    gui_input(page, "Goal z (mm)").fill("1")
    gui_input(page, "Goal z (mm)").press("Enter")
    block_main_thread(page, 400)
    planned = settled(server, st["job"])
    assert planned["scenario"]["goal"] == pytest.approx([0.015, 0.001, 0.0])
    box_shows(page, "Goal x (mm)", "15")
    box_shows(page, "Goal z (mm)", "1")
    page.close()


TEXT_FIELDS = (
    "Mesh density (kg/m³)",
    "Mass (g)",
    "Start x (mm)",
    "Start z (mm)",
    "Start θ (deg)",
    "Length (mm, 0 = point)",
    "Goal x (mm)",
    "Goal z (mm)",
    "Goal θ (deg)",
    "Seed",
    "Search on until ≤ switch-overs",
)
SLIDERS = (
    "Finger friction μ",
    "Grip force (N)",
    "μ left",
    "μ right",
    "μ bottom",
    "Along boundary (mm)",
    "Time budget (s)",
    "Robustness margin",
    "Step",
    "Speed (steps/s)",
)
CHECKBOXES = (
    "Stop at first plan",
    "Re-plan on change",
    "Play new plans",
    "Tree (C-space)",
    "Wrench space",
    "Force arrows",
)
DROPDOWNS = ("Scenario", "Mesh units", "Edit pusher")
UNNAMED = re.compile(
    r"^\s*- (textbox|slider|spinbutton|checkbox|combobox|searchbox)\b(?! \")", re.M
)
"""A line of Playwright's ARIA snapshot for a control without a name (``- textbox: "0"``;
a named one reads ``- textbox "Mass (g)": "202"``)."""


def test_every_input_is_named_by_its_label(browser, fields_scene):
    """Each input's accessible name is its row's visible label: a text field is found by
    ``get_by_label`` and is the box beside that label; a slider and its number box by
    their roles and the label; and the page has no unnamed control."""
    server = fields_scene
    page = open_page(browser, server.url + "/scene/", 1280, 900)
    for label in TEXT_FIELDS:
        found = page.get_by_label(label, exact=True)
        assert found.count() == 1, label
        beside = gui_input(page, label).element_handle()
        assert found.evaluate("(el, beside) => el === beside", beside), label
        assert page.get_by_role("textbox", name=label, exact=True).count() == 1, label
    for label in SLIDERS:
        assert page.get_by_role("slider", name=label, exact=True).count() == 1, label
        box = page.get_by_role("textbox", name=label, exact=True)
        assert box.count() == 1, label
        assert box.evaluate(
            "(el, beside) => el === beside", gui_input(page, label).element_handle()
        )
    for label in CHECKBOXES:
        named = page.get_by_role("checkbox", name=label, exact=True, include_hidden=True)
        assert named.count() == 1, label
    for label in DROPDOWNS:
        assert page.get_by_role("combobox", name=label, exact=True).count() == 1, label
    unnamed = UNNAMED.findall(page.locator("body").aria_snapshot())
    assert not unnamed, page.locator("body").aria_snapshot()
    page.close()


def test_a_commit_with_nothing_to_change_says_so(browser, fields_scene):
    """Enter on a box that shows the value in use, or the same number written otherwise,
    changes nothing, re-plans nothing, and says so."""
    server = fields_scene
    st = settled(server, state(server)["job"] - 1)
    shown = f"{st['scenario']['mass'] * 1e3:g}"
    page = open_page(browser, server.url + "/scene/", 1280, 800)
    box_shows(page, LABEL, shown)
    gui_input(page, LABEL).press("Enter")
    says(page, rf"nothing to commit: Mass \(g\) {shown} in use")
    type_into(page, "Goal z (mm)", "abc")  # another message in its place
    says(page, r"change refused")
    type_into(page, LABEL, f"{shown}.00")
    says(page, rf"nothing to commit: Mass \(g\) {shown} in use")
    box_shows(page, LABEL, shown)
    now = state(server)
    assert now["job"] == st["job"] and now["scenario"]["mass"] == st["scenario"]["mass"]
    page.close()
