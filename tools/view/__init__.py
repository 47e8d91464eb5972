"""``minwarp view``: the shot's distribution effects appearing in a window (issue 15).

:mod:`tools.view.session` holds the shot and everything the window shows (progressive replay,
output modes, exposure, A/B against a reference, click to focus) without any window, so it is
tested headless; :mod:`tools.view.window` is the moderngl-window (pyglet) window around it;
:mod:`tools.view.overlay` draws the status line and the key help into the image.
"""
