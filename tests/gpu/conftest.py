"""GL fixtures of the runtime tests: one EGL context per session (Mesa llvmpipe in CI), GL errors
checked around every test that uses it."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def gl_session():
    from gpu.context import create_context
    from usd_plugin.errors import MinwarpError

    try:
        ctx = create_context()
    except MinwarpError as err:
        pytest.skip(f"GL tests need an EGL / OpenGL 4.3 context: {err}")
    yield ctx
    ctx.release()


@pytest.fixture
def gl_ctx(gl_session):
    """The session's moderngl context; the test fails if it leaves a GL error behind."""
    assert gl_session.error == "GL_NO_ERROR"  # reading the error also clears a stale one
    yield gl_session
    assert gl_session.error == "GL_NO_ERROR"
