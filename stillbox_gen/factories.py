"""What every generating process makes its texture bank and renderer from: the driver, a pool
worker, a Ray task, a stream's DataLoader worker (each makes its own, inside the process).

Below :mod:`executors`, :mod:`run` and :mod:`stream` (which all call it) and above
:mod:`.world.textures`, :mod:`.gl.renderer` and :mod:`.gl.fake` (imported lazily: a fake-renderer
process never imports OpenGL).
"""

from __future__ import annotations

from .core.config import GeneratorConfig

#: Renderer kinds: ``"gl"`` (:class:`stillbox_gen.gl.renderer.GLRenderer`) or ``"fake"``
#: (:class:`stillbox_gen.gl.fake.FakeRenderer`, no GL). ``"pyrender"`` is the old name of
#: ``"gl"`` (the renderer stopped using pyrender's pass); configs and flags still accept it.
RENDERERS = ("gl", "fake")
RENDERER_ALIASES = {"pyrender": "gl"}
RENDERER_CHOICES = RENDERERS + tuple(RENDERER_ALIASES)


def renderer_kind(name: str) -> str:
    """The canonical kind for ``name`` (``"pyrender"`` -> ``"gl"``); ValueError if unknown."""
    kind = RENDERER_ALIASES.get(name, name)
    if kind not in RENDERERS:
        raise ValueError(f"renderer must be one of {RENDERER_CHOICES}, got {name!r}")
    return kind


def make_bank(cfg: GeneratorConfig, cache_dir=None):
    """The :class:`stillbox_gen.world.textures.TextureBank` of ``cfg``: the user's photos only with
    ``output.textures_dir`` (like the original: photos, no procedural textures), else the
    bundled bank. ``cache_dir``: on-disk texel cache (:mod:`texture_cache`; runs and streams pass
    ``texture_cache.cache_folder(...)``, the user's shared folder), None for none."""
    from .world.textures import TextureBank

    if cfg.output.textures_dir:
        return TextureBank.from_dir(cfg.output.textures_dir, num_procedural=0,
                                    cache_dir=cache_dir)
    return TextureBank.bundled(cache_dir=cache_dir)


def make_renderer(kind: str, cfg: GeneratorConfig, bank, device_index: int | None = None,
                  cache_dir=None):
    """The one renderer factory. ``"gl"`` (or its old name ``"pyrender"``): a
    :class:`stillbox_gen.gl.renderer.GLRenderer` on EGL/OSMesa (EGL device ``device_index``),
    set up from ``cfg.render``, textures from ``bank``, mipmaps cached in ``cache_dir`` (default:
    next to the bank's texels, none for a bank without a cache); ``"fake"``: no GL."""
    if renderer_kind(kind) == "fake":
        from .gl.fake import FakeRenderer

        return FakeRenderer()
    from .gl.renderer import GLRenderer

    r = cfg.render
    return GLRenderer(bank.get, shading=r.shading, backend=r.backend, z_near=r.z_near,
                      z_far=r.z_far, ambient=r.ambient, device_index=device_index,
                      cache_dir=cache_dir or getattr(bank, "cache_dir", None))
