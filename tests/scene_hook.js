// A stand-in for the React devtools hook, installed before the viser client loads: React
// registers every renderer's committed fiber roots with it, which lets scene_probe.js read
// the three.js scene the page actually draws.
window.__prepushFiberRoots = new Set();
window.__REACT_DEVTOOLS_GLOBAL_HOOK__ = {
  renderers: new Map(),
  supportsFiber: true,
  isDisabled: false,
  inject(renderer) {
    const id = this.renderers.size + 1;
    this.renderers.set(id, renderer);
    return id;
  },
  onCommitFiberRoot(_id, root) { window.__prepushFiberRoots.add(root); },
  onCommitFiberUnmount() {},
  onPostCommitFiberRoot() {},
  onScheduleFiberRoot() {},
  checkDCE() {},
};
