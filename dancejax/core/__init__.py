"""What knows no dance: the error base and one-line answers (errors), files written whole or
not at all (io), file names by suffix (paths), padded shapes (shapes), the one Config
(config), how an entry point runs (entry), a small classifier (classify).

The bottom of the house: it imports nothing of dancejax's. Import the modules by their
path (``from dancejax.core import config``); this face hands nothing on.
"""
