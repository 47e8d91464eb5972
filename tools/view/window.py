"""The ``minwarp view`` window: moderngl-window with its pyglet backend (a GLX or WGL window from
pip alone, no Qt), showing :class:`tools.view.session.ViewSession`'s viewport 1:1 with a status
strip under it.

The image is composed on the CPU (viewport, strip, help) and drawn as one texture, so what the
window shows, ``--screenshot`` and the headless path are the same pixels. The replay runs in
the session's worker thread; the window redraws when it reports a new prefix. With
``screenshot``, the window saves the viewport read back from its framebuffer once the replay
has finished, then closes.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

import numpy as np

from tools.view import overlay
from usd_plugin.errors import MinwarpError

#: narrowest window, so the status strip has room for its text (pixels)
MIN_WIDTH = 480
#: f-stops the '[' / ']' keys step by (one stop = a factor sqrt 2); ']' on a pinhole starts here
FIRST_FSTOP = 16.0


def compose(session, help_shown: bool = False, width: int | None = None) -> np.ndarray:
    """(H + strip, max(W, width), 3) uint8: the viewport at the top left, the status strip below."""
    view = session.viewport()
    if help_shown:
        view = overlay.help_panel(view)
    h, w = view.shape[:2]
    out_w = max(w, width or w)
    out = np.zeros((h + overlay.STRIP_HEIGHT, out_w, 3), np.uint8)
    out[:h, :w] = view
    out[h:] = overlay.strip(out_w, status_lines(session))
    return out


def status_lines(session) -> list[str]:
    s = session.status
    first = (f"{session.mode}" + (f" {session.index + 1}/{session.scrub_count()}" if session.scrub_count() > 1 else "")
             + f" | {s.done}/{s.total} samples" + (f", {s.ms_per_sample:.1f} ms/sample" if s.done else "")
             + (f" | est. error {s.estimated_error:.4f} (tolerance {s.tolerance:g})"
                if math.isfinite(s.estimated_error) else "")
             + f" | {session.camera_text()} | exposure {session.exposure:+.1f}"
             + (f" | {session.display_label}" if session.display is not None else ""))
    second = []
    m = session.metrics()
    if session.show_reference:
        second.append("showing the reference (a)")
    elif m is not None:
        second.append(f"SSIM {m[0]:.3f}, PSNR {m[1]:.1f} dB vs reference")
    if s.replan_seconds is not None:
        second.append(f"re-plan {s.replan_seconds:.2f} s")
    if s.message:
        second.append(s.message)
    second.append("h: keys")
    return [first, " | ".join(second)]


def run(session, screenshot: Path | None = None, save_dir: Path | None = None, log=print) -> int:
    """Open the window and run until it is closed (or, with ``screenshot``, until the replay is
    done and the screenshot written). 0, or a MinwarpError when no window can be opened."""
    import moderngl
    import moderngl_window as mglw

    w, h = session.ldi.frame_size
    size = (max(w, MIN_WIDTH), h + overlay.STRIP_HEIGHT)
    try:
        window = mglw.get_local_window_cls("pyglet")(
            title="minwarp view", size=size, resizable=False, vsync=True, gl_version=(3, 3))
    except Exception as err:  # no display, no GLX: one line, not pyglet's traceback
        text = " ".join(str(err).split()) or type(err).__name__
        raise MinwarpError(f"cannot open a window ({text}); is DISPLAY set? (run under xvfb-run for a virtual one)") from None
    mglw.activate_context(window=window)
    ctx = window.ctx
    state = {"dirty": True, "help": False, "closing": False}
    dirty = threading.Event()
    dirty.set()
    on_update = dirty.set

    prog = ctx.program(
        vertex_shader="#version 330\nin vec2 p; out vec2 uv;\n"
                      "void main() { uv = vec2(p.x * 0.5 + 0.5, 0.5 - p.y * 0.5); gl_Position = vec4(p, 0.0, 1.0); }",
        fragment_shader="#version 330\nuniform sampler2D image; in vec2 uv; out vec4 colour;\n"
                        "void main() { colour = vec4(texture(image, uv).rgb, 1.0); }")
    quad = ctx.buffer(np.array([-1, -1, 1, -1, -1, 1, 1, 1], np.float32).tobytes())
    vao = ctx.vertex_array(prog, [(quad, "2f", "p")])
    texture = ctx.texture(size, 3)
    texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
    ctx.pixel_pack_alignment = ctx.pixel_unpack_alignment = 1
    keys = window.keys

    def replan(**change) -> None:
        try:
            seconds = session.replan(on_update=on_update, **change)
            log(f"minwarp view: re-planned in {seconds:.2f} s ({session.camera_text()})")
        except MinwarpError as err:
            session.status.message = str(err)
        dirty.set()

    def on_key(key, action, modifiers) -> None:
        if action != keys.ACTION_PRESS:
            return
        modes = session.modes()
        numbers = [keys.NUMBER_1, keys.NUMBER_2, keys.NUMBER_3, keys.NUMBER_4, keys.NUMBER_5, keys.NUMBER_6,
                   keys.NUMBER_7]
        if key in (keys.Q, keys.ESCAPE):
            state["closing"] = True
        elif key in numbers:
            wanted = ("beauty", "left", "right", "anaglyph", "layer", "depth", "flow")[numbers.index(key)]
            if wanted in modes:
                session.set_mode(wanted)
        elif key == keys.LEFT:
            session.scrub(-1)
        elif key == keys.RIGHT:
            session.scrub(1)
        elif key == keys.MINUS:
            session.exposure -= 0.5
        elif key == keys.EQUAL:
            session.exposure += 0.5
        elif key == keys.O and session.display is not None:
            session.use_display = not session.use_display
        elif key == keys.A and session.reference is not None:
            session.show_reference = not session.show_reference
        elif key == keys.H:
            state["help"] = not state["help"]
        elif key == keys.S:
            save_viewport(session, save_dir or Path("."), log)
        elif key in (keys.LEFT_BRACKET, keys.RIGHT_BRACKET):
            f = session.shot.camera_at(session.shot.frame).f_stop if session.shot is not None else 0.0
            up = key == keys.RIGHT_BRACKET
            new = FIRST_FSTOP if f <= 0 else f * (2 ** 0.5 if up else 2 ** -0.5)
            replan(fstop=float(np.clip(new, 0.5, 64.0)))
        dirty.set()

    def on_click(x, y, button) -> None:
        click(session, int(x), int(y), on_update, log)
        dirty.set()

    window.key_event_func = on_key
    window.mouse_press_event_func = on_click
    session.start_replay(on_update)
    try:
        while not window.is_closing and not state["closing"]:
            if dirty.is_set():
                dirty.clear()
                texture.write(compose(session, state["help"], size[0]).tobytes())
            window.clear()
            texture.use(0)
            vao.render(moderngl.TRIANGLE_STRIP)
            window.swap_buffers()
            if screenshot is not None and not session.replaying and not dirty.is_set():
                shown = np.frombuffer(window.fbo.read(components=3, alignment=1), np.uint8).reshape(size[1], size[0], 3)
                image = np.flipud(shown)[:h, :w]  # the framebuffer's rows run bottom-up
                write_png(screenshot, image)
                log(f"minwarp view: wrote {screenshot} ({w}x{h}, {session.status.done} samples)")
                break
    finally:
        session.stop()
        window.close()
        window.destroy()
    return 0


def click(session, x: int, y: int, on_update=None, log=print) -> float | None:
    """What a mouse press at window pixel (x, y) does (top-left origin): refocus on the surface
    there when it is inside the viewport; the re-plan seconds, None when nothing changed."""
    w, h = session.ldi.frame_size
    if not (0 <= x < w and 0 <= y < h):
        return None
    try:
        seconds = session.focus_at(x, y, on_update)
    except MinwarpError as err:
        session.status.message = str(err)
        return None
    if seconds is None:
        session.status.message = f"no surface at ({x}, {y})"
    else:
        log(f"minwarp view: focus on ({x}, {y}): {session.camera_text()}, re-planned in {seconds:.2f} s")
    return seconds


def save_viewport(session, folder: Path, log=print) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    k = 1
    while (folder / f"view.{k:04d}.png").exists():
        k += 1
    path = folder / f"view.{k:04d}.png"
    write_png(path, session.viewport())
    log(f"minwarp view: wrote {path}")
    return path


def write_png(path: Path, image: np.ndarray) -> Path:
    """(H, W, 3) uint8 as an 8-bit sRGB PNG, atomically (:mod:`flowschema.atomic`)."""
    from PIL import Image

    from flowschema import atomic

    return atomic.write_atomically(Path(path), lambda tmp: Image.fromarray(image).save(tmp, format="PNG"))
