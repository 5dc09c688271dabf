// prepush: a scene field's typed text is committed on Enter and when the box loses focus.
// Each numeric field (server/scene_fields.py) sits in a viser form; submitting the form
// sends the drafts to the server, which parses them and writes back the value in use.
// Viser's message sender keeps only the newest message per 50 ms, so the submit waits
// 80 ms: a last keystroke's update still held back goes out first (the submit would
// otherwise replace it, and the server would commit an older draft).
(() => {
  const formOf = (el) =>
    el instanceof HTMLInputElement && el.type === "text" ? el.closest("form") : null;
  const submit = (form) => setTimeout(() => form.isConnected && form.requestSubmit(), 80);
  document.addEventListener(
    "keydown",
    (e) => {
      const form = formOf(e.target);
      if (e.key !== "Enter" || e.isComposing || !form) return;
      e.preventDefault(); // not the browser's own submit now: ours, after the last keystroke
      e.stopPropagation();
      submit(form);
    },
    true,
  );
  document.addEventListener(
    "focusout",
    (e) => {
      const form = formOf(e.target);
      if (form) submit(form);
    },
    true,
  );
})();
