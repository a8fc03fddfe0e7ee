"""Fitting restitution coefficients against recordings, the paper's figures, and the CLI.

``fitting`` is the one package that couples ``sim``, ``vision`` and ``acoustics``;
nothing imports it.
"""
