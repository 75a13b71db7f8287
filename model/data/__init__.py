"""Dataset folders (DESIGN section 3) read into training batches: index, letterbox, augment."""
