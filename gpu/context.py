"""The runtime's OpenGL context: a moderngl standalone context through EGL (headless), GL 4.3+
for compute shaders. Works on Mesa llvmpipe (software, CI) and on NVIDIA's EGL.
"""

from __future__ import annotations

from usd_plugin.errors import MinwarpError

#: compute shaders and shader storage buffers need OpenGL 4.3
REQUIRED_GL = 430


def create_context(require: int = REQUIRED_GL):
    """A ``moderngl.Context`` (standalone, ``backend='egl'``, version >= ``require``).

    MinwarpError "no EGL / OpenGL 4.3 context available: ..." when moderngl, EGL or a GL 4.3
    driver is missing or fails."""
    try:
        import moderngl
    except ImportError as err:  # pragma: no cover - a dependency
        raise MinwarpError(f"no EGL / OpenGL 4.3 context available: moderngl is not installed ({err})") from None
    try:
        ctx = moderngl.create_standalone_context(backend="egl", require=int(require))
    except Exception as err:  # noqa: BLE001 - glcontext raises plain Exceptions
        raise MinwarpError(f"no EGL / OpenGL 4.3 context available: {err}") from None
    if ctx.version_code < require:
        version = ctx.version_code
        ctx.release()
        raise MinwarpError(f"no EGL / OpenGL 4.3 context available: the driver gives OpenGL {version // 100}.{version % 100 // 10}")
    return ctx


def renderer(ctx) -> str:
    """'<renderer> (<vendor>, GL <version>)', e.g. 'llvmpipe (LLVM 15.0.6, 256 bits) (Mesa, GL 4.5 ...)'."""
    info = ctx.info
    return f"{info.get('GL_RENDERER', '?')} ({info.get('GL_VENDOR', '?')}, GL {info.get('GL_VERSION', '?')})"


def is_software(ctx) -> bool:
    """True on Mesa's software rasterisers (llvmpipe, softpipe, lavapipe)."""
    name = str(ctx.info.get("GL_RENDERER", "")).lower()
    return any(s in name for s in ("llvmpipe", "softpipe", "swrast"))


__all__ = ["create_context", "renderer", "is_software", "REQUIRED_GL"]
