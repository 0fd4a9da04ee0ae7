"""The scene model, pure numpy and deterministic: camera maths (:mod:`.geometry`), per-scene
random streams (:mod:`.seeding`), scene sampling (:mod:`.scene`) and its value types
(:mod:`.scene_model`), the camera motion (:mod:`.trajectory`), meshes (:mod:`.meshes`,
:mod:`.mesh_primitives`), lighting (:mod:`.lighting`) and textures (:mod:`.textures`,
:mod:`.procedural`, their cache :mod:`.texture_cache`). Never touches OpenGL or dataset files."""
