"""Synthetic 360° rigs: procedural scenes, a vectorized ray caster, ground truth and dataset writers."""
