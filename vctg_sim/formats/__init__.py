"""Readers and writers that bring packings made elsewhere into the toolkit's
:class:`~vctg_sim.packing.Packing` (placeholder face, filled in below)."""
