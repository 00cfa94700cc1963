"""Exact discrete results, as functions of natural-unit parameters, beside the paper's continuum formulas.

:mod:`.constants` (the paper's numbers, once), :mod:`.energetics` (chains, rings, sheets, helices),
:mod:`.ring_modes` (linear normal modes of the ring), :mod:`.buckling` (the heavy column's exact threshold) and
:mod:`.elastica` (the classical clamped-clamped elastica, for the confinement scene). Nothing here builds an
OpenMM system: the theory layer sits below the engine's scenes and beside its forces.
"""
