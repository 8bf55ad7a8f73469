"""A controller leaves the run: checkpoints and the AOTInductor export."""
