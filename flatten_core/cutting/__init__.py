"""Cutting a patch so its pattern can meet a strain limit: darts, pieces and their seams.

Below the layout and the pipeline: the pipeline cuts, the layout lays the cut pieces
out, and nothing here imports either (nor the document, the writers or the CLI). The
modules, lowest first; each imports only the ones listed before it and flatten_core's
lower layers (mesh, metrics, release, options, result, errors):

seam_curves  a seam moved onto a smooth curve through the faces: the faces it crosses
             split, each new point on an input face
seams        where a cut's seams run, their two sides in the pattern, the notches on
             them, the pieces' letters
darts        slits cut from the boundary inward until a strain limit holds; the cut
             pattern they leave (``CutPattern``)
pieces       a patch cut into pieces (``max_pieces``), joined again where the limit
             allows, moved onto smooth seams, and split into the patches of one mesh
dart_curves  darts moved off the mesh edges onto smooth curves through the faces

(tests/core/test_imports.py reads this list and fails on an import against it.)
"""
