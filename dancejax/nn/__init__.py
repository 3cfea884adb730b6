"""The network: the statistics it runs with (stats), the mixture head (mixture), the
recurrence's own VJP (recurrence), the one-step cell (cell), its unroll (unroll), the
losses (losses), generation's precision (precision), a trained model as one value and its
folders (checkpoint).
"""
