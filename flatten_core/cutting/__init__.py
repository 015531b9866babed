"""Cutting a patch so its pattern can meet a strain limit: darts, pieces, their seams.

:mod:`.seams` (where a cut's seams run, their two sides, the notches, the pieces'
letters), :mod:`.darts` (slits from the boundary inward, :class:`.darts.CutPattern`) and
:mod:`.pieces` (a patch cut into pieces, ``max_pieces``).
"""
