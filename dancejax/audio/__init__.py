"""Music in: decoding (decode), the STFT features aligned to motion frames (stft), onsets
and beats (rhythm), the features a model hears (music_features), librosa's numba cache
(numba_cache, librosa_warmup), the music-genre recognizer (recognizer). Imports ``core``.
"""
