() => {
  // What this page draws, read from the viser client itself: for every scene node (the
  // outermost fiber, in the three.js renderer's React tree, whose props.name is the node's
  // name) the world pose of the first drawn three.js object under it (a mesh, lines or
  // points: its pose is the node's, viser adds no offset), whether it is shown and its
  // material's colour (linear RGB, 0-1).
  // Needs the React devtools hook stand-in (scene_hook.js) installed before the page loads.
  function quat(e) {  // rotation part of a column-major 4x4 matrix, scale removed -> wxyz
    const sx = Math.hypot(e[0], e[1], e[2]), sy = Math.hypot(e[4], e[5], e[6]),
      sz = Math.hypot(e[8], e[9], e[10]);
    const m = [e[0] / sx, e[4] / sy, e[8] / sz, e[1] / sx, e[5] / sy, e[9] / sz,
      e[2] / sx, e[6] / sy, e[10] / sz];
    const t = m[0] + m[4] + m[8];
    let w, x, y, z;
    if (t > 0) {
      const s = 0.5 / Math.sqrt(t + 1); w = 0.25 / s;
      x = (m[7] - m[5]) * s; y = (m[2] - m[6]) * s; z = (m[3] - m[1]) * s;
    } else if (m[0] > m[4] && m[0] > m[8]) {
      const s = 2 * Math.sqrt(1 + m[0] - m[4] - m[8]);
      w = (m[7] - m[5]) / s; x = 0.25 * s; y = (m[1] + m[3]) / s; z = (m[2] + m[6]) / s;
    } else if (m[4] > m[8]) {
      const s = 2 * Math.sqrt(1 + m[4] - m[0] - m[8]);
      w = (m[2] - m[6]) / s; x = (m[1] + m[3]) / s; y = 0.25 * s; z = (m[5] + m[7]) / s;
    } else {
      const s = 2 * Math.sqrt(1 + m[8] - m[0] - m[4]);
      w = (m[3] - m[1]) / s; x = (m[2] + m[6]) / s; y = (m[5] + m[7]) / s; z = 0.25 * s;
    }
    return w < 0 ? [-w, -x, -y, -z] : [w, x, y, z];
  }
  const out = {};
  for (const root of window.__prepushFiberRoots || []) {
    const stack = [root.current];
    while (stack.length) {
      const f = stack.pop();
      if (!f) continue;
      const p = f.memoizedProps;
      if (p && typeof p.name === "string" && p.name.startsWith("/") && !(p.name in out)) {
        const sub = [f.child];
        while (sub.length) {
          const g = sub.pop();
          if (!g) continue;
          const s = g.stateNode;
          const o = s && (s.isObject3D ? s : s.object);
          if (o && o.isObject3D && (o.isMesh || o.isLine || o.isPoints || o.isLineSegments2
              || o.type === "LineSegments2" || o.isInstancedMesh)) {
            o.updateWorldMatrix(true, false);
            let shown = true;
            for (let a = o; a; a = a.parent) shown = shown && a.visible;
            const e = o.matrixWorld.elements;
            const m = Array.isArray(o.material) ? o.material[0] : o.material;
            const color = m && m.color ? [m.color.r, m.color.g, m.color.b] : null;
            out[p.name] = {position: [e[12], e[13], e[14]], wxyz: quat(e), shown, color};
            break;
          }
          if (g.sibling) sub.push(g.sibling);
          if (g.child) sub.push(g.child);
        }
      }
      if (f.sibling) stack.push(f.sibling);
      if (f.child) stack.push(f.child);
    }
  }
  return out;
}
