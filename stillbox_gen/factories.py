"""What every generating process makes its texture bank and renderer from: the driver, a pool
worker, a Ray task, a stream's DataLoader worker (each makes its own, inside the process).

Below :mod:`executors`, :mod:`run` and :mod:`stream` (which all call it) and above
:mod:`textures`, :mod:`render` and :mod:`render_fake` (imported lazily: a fake-renderer
process never imports OpenGL).
"""

from __future__ import annotations

from .core.config import GeneratorConfig

RENDERERS = ("pyrender", "fake")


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


def make_renderer(kind: str, cfg: GeneratorConfig, bank, device_index: int | None = None):
    """``"pyrender"`` (EGL/OSMesa, on EGL device ``device_index``; settings from
    ``cfg.render``, textures from ``bank``, mipmaps cached next to the bank's texels) or
    ``"fake"`` (no GL)."""
    if kind == "fake":
        from .gl.fake import FakeRenderer

        return FakeRenderer()
    from .gl.renderer import make_renderer as make_gl_renderer

    return make_gl_renderer(cfg.render, bank.get, device_index=device_index,
                            cache_dir=getattr(bank, "cache_dir", None))
