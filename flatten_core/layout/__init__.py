"""Laying patterns out on the stock: the grain, rows, nesting, several patches on a sheet.

:mod:`.grain` (a pattern turned so a 3D direction runs along +x), :mod:`.nesting`
(``layout="nest"``) and :mod:`.sheet` (several patterns laid out as one result, in rows by
default).
"""
