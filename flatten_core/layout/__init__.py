"""Laying patterns out on the stock: the grain, each pattern's place, rows, nesting, the sheet.

Above the cutting (a sheet of pieces carries their ``CutPattern``), below the pipeline
(which flattens each patch or piece and hands the patterns here); nothing here imports
the pipeline, the document, the writers or the CLI. The modules, lowest first; each
imports only the ones listed before it, the cutting and flatten_core's lower layers
(mesh, metrics, release, options, result, errors):

grain      a pattern turned rigidly so that a 3D direction runs along +x (``grain``)
placement  where a pattern goes (a turn and a shift), its hull and least-area rectangle
rows       ``layout="rows"``: the least-area rectangles packed in rows
nesting    ``layout="nest"``: the outlines nested on a roll or on sheets (sparrow)
sheet      several patterns laid out and measured as one result; the stock it uses

(tests/core/test_imports.py reads this list and fails on an import against it.)
"""
