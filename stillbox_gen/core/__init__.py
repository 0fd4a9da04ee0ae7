"""stillbox_gen.core."""
