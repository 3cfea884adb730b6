"""The dance corpus: its files (files), one clip or song through the cache (clips), the
dataset split and paired (dataset), training windows (batches), ``python -m dancejax
data`` (summary).
"""
