"""How a trained model dances: the settings it checks (settings), the one generation path
(generate), post-processing (post), the live Dancer (dancer), songs to files (sampling,
what ``sample.py`` runs).
"""
