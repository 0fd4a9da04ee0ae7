"""The generator's base layer, imported by every room above it: the typed configuration
(:mod:`.config`, its coercion :mod:`.coerce` and dataclass I/O :mod:`.dataclass_io`, the
presets :mod:`.presets`, split fractions :mod:`.splits`), path containment (:mod:`.safepath`)
and progress reporting (:mod:`.progress`). Imports nothing of the package above it."""
