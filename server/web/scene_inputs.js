// prepush: a scene field's typed text is committed on Enter and when the box loses focus.
// Each numeric field (server/scene_fields.py) sits in a viser form. Its keystrokes are a
// draft the page keeps to itself: viser would send each one to the server, which shares a
// text box's value with every open page, so the others showed what someone was half-way
// through typing, and a refusal that reset the boxes wiped drafts in other groups. On
// commit the form's drafts are handed to viser (one update each) and the form submitted;
// the server parses them and writes back the value in use.
//
// Viser's message sender keeps only the newest message, of any element, per 50 ms: an
// update followed within 50 ms by another message (the form's own "dirty" message, sent
// right after a box's first change; another form's submit) was never sent, and the server
// committed the value in use instead of the draft. So everything this script hands to
// viser goes through one outbox, 80 ms apart.
//
// A slider's own number box (viser's NumberInput beside the track) sent every keystroke
// that parsed ("0" of "0.7" went to the server and re-planned), emptied itself on letters
// while the slider kept its value, and clamped out-of-range numbers on blur without a
// word. Here its keystrokes are a draft the page keeps to itself (their input events never
// reach React) until Enter or leaving the box: a number in the slider's range is then
// handed to viser once (the one value sent); anything else puts back the value in use
// and says why under the row. The server still judges the value sent (the scenario's
// validation), and writes the value in use back to every page.
//
// A commit never loses its text. Even 80 ms apart, the outbox's timers fire back to back
// when the page stalls (a slow frame on a loaded machine), and the newest message then
// replaced the others: the form's submit reached the server without the box's update, and
// the edit was lost without a word. So a commit goes past that sender, straight onto the
// websocket, which keeps every message in order: each box's draft, then the submit. The
// server takes each box's text from its update as it arrives and hands the texts to the
// commit with the submit (server/scene_gui.py). The outbox stays for a client whose
// internals are not where this script looks.
//
// Every input is named by its row's label. Viser writes <label for=ID> beside each input,
// but only checkboxes and dropdowns carry that ID: its text boxes, sliders and a slider's
// number box had no accessible name (a screen reader, or a test's get_by_label, could not
// find "Mass (g)"). Each is tied to its label with aria-labelledby, as rows appear.
(() => {
  const formOf = (el) =>
    el instanceof HTMLInputElement && el.type === "text" ? el.closest("form") : null;
  let passing = null; // the input event we hand to React ourselves
  /** Hand the box's text to React (viser's onChange sends it to the server). React fires
   * onChange only for a value its tracker has not seen, and a script or a test filling the
   * box through the value setter feeds the tracker: forget what it saw. */
  const pass = (box) => {
    box._valueTracker?.setValue("\u0000not-seen");
    passing = new Event("input", { bubbles: true });
    try {
      box.dispatchEvent(passing);
    } finally {
      passing = null;
    }
  };
  const GAP_MS = 80; // > viser's 50 ms: each message of ours finds the sender free
  let nextFree = 0; // performance.now() when the outbox may hand viser the next one
  const outbox = (send) => {
    const now = performance.now();
    const at = Math.max(now, nextFree);
    nextFree = at + GAP_MS;
    setTimeout(send, at - now);
  };
  const nativeValue = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value");

  /** React's fiber of a DOM element, whose ``return`` chain leads up through viser's
   * components. */
  const fiberOf = (el) => {
    const key = Object.keys(el).find((k) => k.startsWith("__reactFiber$"));
    return key ? el[key] : null;
  };
  /** The viser element (box, slider, form) a DOM element belongs to: the nearest
   * component above it that has a uuid. */
  const uuidOf = (el) => {
    for (let f = fiberOf(el); f; f = f.return) {
      if (typeof f.memoizedProps?.uuid === "string") return f.memoizedProps.uuid;
    }
    return null;
  };
  /** Viser's viewer context above ``el``: its websocket sender (unthrottled, in order)
   * and the GUI store's actions; null if not found or not connected. */
  const viewerOf = (el) => {
    for (let f = fiberOf(el); f; f = f.return) {
      const v = f.memoizedProps?.value;
      if (typeof v?.guiActions?.updateGuiProps === "function" && v.mutable?.current) {
        return typeof v.mutable.current.sendMessage === "function" ? v : null;
      }
    }
    return null;
  };
  /** Send a GUI element's new value now, past viser's 50 ms sender, and keep the page's
   * own copy of it in step (what viser's own setValue does, minus the throttle). */
  const sendValue = (viewer, uuid, value) => {
    viewer.guiActions.updateGuiProps(uuid, { value });
    viewer.mutable.current.sendMessage({ type: "GuiUpdateMessage", uuid, updates: { value } });
  };

  /** A box showing the value in use (React keeps its value attribute at what it rendered). */
  const inUseShown = (box) => box.value === box.getAttribute("value");
  const textBoxes = (form) => [...form.querySelectorAll("input")].filter((b) => b.type === "text");

  /** Commit a form: each box's draft, then the submit, on the websocket in this order; a
   * box showing the value in use is not sent (the server has its text). */
  const submit = (form) => {
    const viewer = viewerOf(form);
    const formId = uuidOf(form);
    const boxes = textBoxes(form);
    if (viewer && formId && boxes.every(uuidOf)) {
      for (const box of boxes) if (!inUseShown(box)) sendValue(viewer, uuidOf(box), box.value);
      viewer.mutable.current.sendMessage({ type: "GuiFormSubmitMessage", uuid: formId });
      return;
    }
    for (const box of boxes) {
      if (inUseShown(box)) continue;
      const draft = box.value; // what was committed, whatever arrives meanwhile
      outbox(() => {
        nativeValue.set.call(box, draft);
        pass(box);
      });
    }
    outbox(() => form.isConnected && form.requestSubmit());
  };

  /** The slider beside a slider's number box, or null for any other input. */
  const sliderOf = (el) => {
    if (!(el instanceof HTMLInputElement) || !el.classList.contains("mantine-NumberInput-input"))
      return null;
    const row = el.closest(".mantine-NumberInput-root")?.parentElement;
    return row?.querySelector(":scope > .mantine-Slider-root [role=slider]") ?? null;
  };
  const rowOf = (el) => el.closest(".mantine-NumberInput-root").parentElement;
  const labelOf = (el) => {
    const id = rowOf(el).querySelector(":scope > .mantine-Slider-root")?.id;
    const label = id && document.querySelector(`label[for="${CSS.escape(id)}"]`);
    return label ? label.textContent.trim() : "value";
  };

  // The same grammar as server/scene_fields.py: a decimal with an optional exponent.
  const NUMBER = /^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$/;

  /** What the box showed last as React knows it: the value in use. */
  const inUse = (box, slider) => box.getAttribute("value") ?? slider.getAttribute("aria-valuenow");

  const NOTE = "prepush-slider-note";
  const clearNote = (box) => rowOf(box).parentElement.querySelector(`:scope > .${NOTE}`)?.remove();
  const note = (box, text) => {
    clearNote(box);
    const div = document.createElement("div");
    div.className = NOTE;
    div.setAttribute("role", "alert");
    div.textContent = text;
    div.style.cssText = "font-size: 0.75em; color: #c92a2a; text-align: right; padding-top: 2px;";
    rowOf(box).after(div);
  };

  /** The props viser gave Mantine's NumberInput for this box (decimalScale: the places
   * it shows; onChange: viser's own handler, which sends the value), or null. */
  const viserProps = (box) => {
    const key = Object.keys(box).find((k) => k.startsWith("__reactFiber$"));
    let found = null; // the outermost component with a decimalScale: viser's element
    for (let f = key && box[key]; f; f = f.return) {
      const p = f.memoizedProps;
      if (Number.isInteger(p?.decimalScale) && typeof p.onChange === "function") found = p;
    }
    return found;
  };

  const quoted = (t) => JSON.stringify(t.length <= 24 ? t : t.slice(0, 23) + "…");
  const plain = (n) => {
    const s = String(n);
    return s.includes("e") ? n.toFixed(12).replace(/\.?0+$/, "") : s;
  };

  /** Use the slider box's draft: a number in range goes to viser, once; else revert. */
  const commitSlider = (box, slider) => {
    const shown = inUse(box, slider);
    const typed = box.value.trim();
    const t = typed.replace(/[\u2212\u2013]/g, "-").replace(/ /g, "");
    if (Number(t) === Number(shown) && t !== "") {
      box.value = shown; // nothing changes: show it as used
      clearNote(box);
      return;
    }
    const lo = Number(slider.getAttribute("aria-valuemin"));
    const hi = Number(slider.getAttribute("aria-valuemax"));
    const n = Number(t);
    let why = null;
    if (!t) why = "the box is empty: type a number";
    else if (!NUMBER.test(t)) why = `${quoted(typed)} is not a number`;
    else if (!Number.isFinite(n)) why = `${quoted(typed)} is not a finite number`;
    else if (n < lo || n > hi) why = `${quoted(typed)} is outside the slider's ${lo} to ${hi}`;
    if (why !== null) {
      box.value = shown; // through React's own setter: React knows the box shows this
      note(box, `${labelOf(box)}: ${why}; ${shown} is in use`);
      return;
    }
    // The box shows the slider's precision (viser's decimalScale): send what it can show.
    const props = viserProps(box);
    const sent = props ? Number(n.toFixed(props.decimalScale)) : n;
    if (sent === Number(shown)) {
      box.value = shown;
      note(box, `${labelOf(box)}: ${quoted(typed)} rounds to ${shown}, in use`);
      return;
    }
    if (sent === n) clearNote(box);
    else note(box, `${labelOf(box)}: ${quoted(typed)} → ${plain(sent)} (the slider's precision)`);
    const viewer = viewerOf(box);
    const sliderId = uuidOf(box);
    if (viewer && sliderId) {
      box.value = plain(sent);
      sendValue(viewer, sliderId, sent); // the one value sent
      return;
    }
    if (props) {
      box.value = plain(sent);
      outbox(() => props.onChange(sent)); // viser's handler: the one value sent
      return;
    }
    // (No handler found: past React's value tracker, so its onChange fires.)
    outbox(() => {
      nativeValue.set.call(box, plain(sent));
      pass(box);
    });
  };

  // Keystrokes, pastes and drops in a slider's box or a numeric field stay a draft: React
  // never sees them (nor the browser's change event before a blur, which React also reads
  // as an edit).
  for (const kind of ["input", "change"]) {
    document.addEventListener(
      kind,
      (e) => {
        if (e !== passing && (sliderOf(e.target) || formOf(e.target))) e.stopPropagation();
      },
      true,
    );
  }
  document.addEventListener(
    "keydown",
    (e) => {
      if (e.key !== "Enter" || e.isComposing) return;
      const slider = sliderOf(e.target);
      if (slider) {
        e.preventDefault();
        e.stopPropagation();
        commitSlider(e.target, slider);
        return;
      }
      const form = formOf(e.target);
      if (!form) return;
      e.preventDefault(); // not the browser's own submit now: ours, after the last keystroke
      e.stopPropagation();
      submit(form);
    },
    true,
  );
  document.addEventListener(
    "focusout",
    (e) => {
      const slider = sliderOf(e.target);
      if (slider) return commitSlider(e.target, slider); // before Mantine's blur (its clamp)
      const form = formOf(e.target);
      // Leaving a box commits its form's drafts; passing through boxes commits nothing.
      if (form && !textBoxes(form).every(inUseShown)) submit(form);
    },
    true,
  );

  /** Tie each unnamed input of a viser row to the row's label (its accessible name). */
  const CONTROLS = "input:not([type=hidden]):not([type=file]), textarea, [role=slider]";
  const nameControls = () => {
    for (const label of document.querySelectorAll("label[for]")) {
      const target = document.getElementById(label.htmlFor);
      if (target?.matches("input, select, textarea, button")) continue; // named by for=
      const row = label.closest(".mantine-Flex-root"); // viser's row: label, then input
      if (!row) continue;
      if (!label.id) label.id = `prepush-label-${label.htmlFor}`;
      for (const el of row.querySelectorAll(CONTROLS)) {
        if (el.getAttribute("aria-labelledby") !== label.id) {
          el.setAttribute("aria-labelledby", label.id);
        }
      }
    }
  };
  let naming = false; // one pass per batch of DOM changes
  const nameSoon = () => {
    if (naming) return;
    naming = true;
    queueMicrotask(() => {
      naming = false;
      nameControls();
    });
  };
  const watch = () => {
    new MutationObserver(nameSoon).observe(document.body, { childList: true, subtree: true });
    nameControls();
  };
  if (document.body) watch();
  else document.addEventListener("DOMContentLoaded", watch);
})();
