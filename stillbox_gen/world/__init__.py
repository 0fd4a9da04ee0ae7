"""stillbox_gen.world."""
