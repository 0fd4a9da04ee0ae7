"""stillbox_gen: Still Box-style synthetic sequences with exact depth, poses and intrinsics."""

__version__ = "0.1.0"
# On-disk format version (dataset.json "format_version"); the reader accepts every version in
# READABLE_FORMAT_VERSIONS and refuses newer ones. 2: scenes calibrated to the original Still Box,
# world-fixed lights in the scene description, splits by scene (docs/conventions.md). 3: JPEG
# frames encoded by libjpeg-turbo through simplejpeg by default, the encoder always named in the
# saved config (output.jpeg_encoder); the layout is format 2's (docs/scenes.md, "Format versions").
# 4: per-primitive materials (the original's look by default; materials.mode=matte renders format
# 3's frames), each primitive's "material" in its scene description, a materials config section.
# 5: format 4 plus extra ground truth files (output.outputs: flow, normals, instances) listed
# per scene; written only when they are on, so a run without them still writes format 4.
FORMAT_VERSION = 4
EXTRAS_FORMAT_VERSION = 5
READABLE_FORMAT_VERSIONS = (1, 2, 3, 4, 5)
