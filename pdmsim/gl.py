"""Choose MuJoCo's off-screen OpenGL backend once, at import, before ``mujoco`` is imported.

MuJoCo's Python bindings read ``MUJOCO_GL`` when ``mujoco`` is first imported (and PyOpenGL
reads ``PYOPENGL_PLATFORM`` when ``OpenGL`` is first imported); neither can be changed later in
the same process. With ``MUJOCO_GL`` unset MuJoCo falls back to GLFW, which needs a display, so
a headless machine could not render at all. This module therefore runs first (``pdmsim``
imports it before anything else) and, unless the user already chose, sets:

- ``egl``    when libEGL loads and a device display initialises (a GPU, or Mesa's llvmpipe on
             the CPU), else
- ``osmesa`` when libOSMesa loads and creates a context (software rendering), else
- nothing: rendering is unavailable and :func:`require_gl` says how to fix it.

The probes call the C libraries through ``ctypes`` in this process (about 20 ms for EGL on
llvmpipe); they do not import mujoco or PyOpenGL, so the choice is still free when they run.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import importlib.util
import os
import sys
import warnings

from .errors import InputError

FIX = "install libegl1 and libegl-mesa0 (or libosmesa6), or set MUJOCO_GL=egl|osmesa"


class RenderUnavailable(InputError):
    """No working OpenGL backend: a one-line message naming the fix.

    A subclass of :class:`InputError` so the command reports it on one line and exits 2.
    """


# --------------------------------------------------------------------------------------------
# Probes (ctypes only; each returns an error string, or None when the backend works)

_EGL_PLATFORM_DEVICE_EXT = 0x313F
_OSMESA_RGBA = 0x1908  # == GL_RGBA


def _load(*names: str):
    """The first of ``names`` (sonames, or a bare name for ctypes.util) that loads, else None."""
    for name in names:
        path = name if ".so" in name else ctypes.util.find_library(name)
        if not path:
            continue
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def _probe_egl() -> str | None:
    lib = _load("libEGL.so.1", "EGL")
    if lib is None:
        return "libEGL.so.1 not found"
    gpa = lib.eglGetProcAddress
    gpa.restype = ctypes.c_void_p
    gpa.argtypes = [ctypes.c_char_p]
    query_ptr = gpa(b"eglQueryDevicesEXT")
    display_ptr = gpa(b"eglGetPlatformDisplayEXT")
    if not query_ptr or not display_ptr:
        # MuJoCo's EGL context needs EGL_EXT_device_enumeration + EXT_platform_device.
        return "EGL lacks the device-platform extensions (no EGL vendor such as libegl-mesa0?)"
    query = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                             ctypes.POINTER(ctypes.c_int))(query_ptr)
    get_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p,
                                   ctypes.c_void_p)(display_ptr)
    devices = (ctypes.c_void_p * 16)()
    count = ctypes.c_int(0)
    if not query(16, devices, ctypes.byref(count)) or count.value < 1:
        return "EGL reports no devices"
    lib.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int),
                                  ctypes.POINTER(ctypes.c_int)]
    lib.eglTerminate.argtypes = [ctypes.c_void_p]
    major, minor = ctypes.c_int(), ctypes.c_int()
    # MuJoCo takes the first device whose display initialises; succeed if any does.
    for k in range(count.value):
        display = get_display(_EGL_PLATFORM_DEVICE_EXT, devices[k], None)
        if display and lib.eglInitialize(display, ctypes.byref(major), ctypes.byref(minor)):
            lib.eglTerminate(display)
            return None
    return f"none of {count.value} EGL device(s) initialised"


def _probe_osmesa() -> str | None:
    lib = _load("libOSMesa.so.8", "libOSMesa.so.6", "OSMesa")
    if lib is None:
        return "libOSMesa not found"
    create = lib.OSMesaCreateContextExt
    create.restype = ctypes.c_void_p
    create.argtypes = [ctypes.c_uint, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_void_p]
    context = create(_OSMESA_RGBA, 24, 8, 0, None)
    if not context:
        return "OSMesaCreateContextExt failed"
    lib.OSMesaDestroyContext.argtypes = [ctypes.c_void_p]
    lib.OSMesaDestroyContext(context)
    return None


_PROBES = {"egl": _probe_egl, "osmesa": _probe_osmesa}


def _safe_probe(name: str) -> str | None:
    try:
        return _PROBES[name]()
    except Exception as err:  # a broken driver must not break `import pdmsim`
        return f"{type(err).__name__}: {err}"


# --------------------------------------------------------------------------------------------
# The choice, made once at import

_PROBE_ERRORS: dict[str, str] = {}


def _choose() -> tuple[str | None, str]:
    """(backend, how it was chosen). Sets MUJOCO_GL / PYOPENGL_PLATFORM when it chooses."""
    late = "mujoco" in sys.modules
    if late:
        loaded = _loaded_backend()
        if loaded in ("egl", "osmesa") or os.environ.get("MUJOCO_GL", "").strip():
            return loaded, "mujoco was imported before pdmsim.gl"
        if "OpenGL" in sys.modules:  # PyOpenGL's platform is fixed: nothing can be rebound
            return loaded, "mujoco and OpenGL were imported before pdmsim.gl"
    else:
        user = os.environ.get("MUJOCO_GL", "").strip().lower()
        if user:
            if user in ("egl", "osmesa"):
                os.environ.setdefault("PYOPENGL_PLATFORM", user)
            return user, "MUJOCO_GL set by the user"
    if importlib.util.find_spec("OpenGL") is None:
        _PROBE_ERRORS["pyopengl"] = "PyOpenGL is not installed (pip install PyOpenGL)"
        return (_loaded_backend() if late else None), "PyOpenGL missing"
    for name in ("egl", "osmesa"):
        err = _safe_probe(name)
        if err is None:
            os.environ["MUJOCO_GL"] = name
            os.environ["PYOPENGL_PLATFORM"] = name
            if late:
                return _rebind(name)
            return name, "probed"
        _PROBE_ERRORS[name] = err
    return (_loaded_backend() if late else None), "probed"


def _rebind(name: str) -> tuple[str | None, str]:
    """mujoco was imported first (and bound GLFW, which needs a display) but PyOpenGL was not:
    point mujoco's ``GLContext`` at the headless backend. ``mujoco.Renderer`` looks the class
    up on ``mujoco.rendering.classic.gl_context`` each time it is built, so this takes."""
    import importlib

    import mujoco
    from mujoco.rendering.classic import gl_context

    try:
        cls = importlib.import_module(f"mujoco.{name}").GLContext
    except Exception as err:
        _PROBE_ERRORS[name] = f"importing mujoco.{name} failed: {type(err).__name__}: {err}"
        return _loaded_backend(), "mujoco was imported before pdmsim.gl"
    gl_context.GLContext = cls
    mujoco.GLContext = cls
    return name, "rebound after mujoco was imported before pdmsim.gl"


def _loaded_backend() -> str | None:
    """The backend of the GLContext class the imported mujoco bound, e.g. 'egl', or None."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:
        return None
    cls = getattr(gl_context, "GLContext", None)
    if cls is None:
        return None
    module = getattr(cls, "__module__", "")  # 'mujoco.egl', 'mujoco.osmesa', 'mujoco.glfw'
    if module.startswith("mujoco."):
        return module.split(".")[1]
    return None  # the placeholder class mujoco installs when the backend failed to import


_BACKEND, _HOW = _choose()
_VERIFIED: str | None = None  # "ok" or the error message, after require_gl() tried a context


def gl_backend() -> str | None:
    """The OpenGL backend MuJoCo will use ('egl', 'osmesa', 'glfw', ...), or None if none."""
    return _BACKEND


def require_gl() -> str:
    """Return the backend name after creating one real MuJoCo GL context; the result is cached.

    Raises :class:`RenderUnavailable` (one line, with the fix) when rendering cannot work.
    """
    global _VERIFIED
    if _VERIFIED is None:
        _VERIFIED = _verify()
    if _VERIFIED != "ok":
        raise RenderUnavailable(_VERIFIED)
    return _BACKEND  # type: ignore[return-value]


def _verify() -> str:
    if _BACKEND is None:
        why = "; ".join(f"{k}: {v}" for k, v in _PROBE_ERRORS.items()) or _HOW
        return f"cannot render: no OpenGL backend ({why}); {FIX}"
    late = ", and mujoco was imported before pdmsim" if _HOW.startswith("mujoco") else ""
    if _BACKEND == "glfw" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return f"cannot render: MuJoCo GL backend 'glfw' needs a display{late}; {FIX}"
    try:
        # Inside the try: with a backend whose libraries are missing, `import mujoco` itself
        # raises (PyOpenGL fails while mujoco binds its GLContext).
        import mujoco

        with warnings.catch_warnings():
            # GLFW without a display only warns and hands back a null window: make it fail.
            warnings.simplefilter("error")
            context = mujoco.GLContext(16, 16)
            context.make_current()
            context.free()
    except Exception as err:
        msg = " ".join(str(err).split())[:200]
        return (f"cannot render: MuJoCo GL backend {_BACKEND!r} failed{late} "
                f"({type(err).__name__}: {msg}); {FIX}")
    return "ok"
