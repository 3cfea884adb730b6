"""The programs: the commands behind ``train.py`` and ``sample.py`` (cli), live dancing
(live), ``convert``, ``view`` and ``retarget``. The top of the house.
"""
