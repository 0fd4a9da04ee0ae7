"""stillbox_gen.gl."""
