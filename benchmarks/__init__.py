"""Benchmarks behind ``beadcol bench STAGE``: each prints medians, ratios against a baseline
run in the same process, and the machine it ran on.  Never imported by the analysis code.
"""
