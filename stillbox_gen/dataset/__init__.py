"""stillbox_gen.dataset."""
