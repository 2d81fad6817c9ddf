// One animation-frame loop per canvas view: draw when something changed. The next frame is
// asked for before drawing, so a draw that throws (the error still reaches the page's console)
// does not stop the view from ever drawing again.

/** Call `view.draw()` on each animation frame while `view.dirty` is set. */
export function redrawWhenDirty(view) {
  const loop = () => {
    requestAnimationFrame(loop);
    if (view.dirty) view.draw();
  };
  requestAnimationFrame(loop);
}
