"""stillbox_gen.tools."""
