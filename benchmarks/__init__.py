"""Benchmark scripts (run each as ``python benchmarks/<name>.py``) and their shared helpers (:mod:`.common`).

A package so that the tests import the scripts' functions (``from benchmarks import policy_benchmark``) with
the repository root on the path (pytest's ``pythonpath``); run as a script, each puts the root there itself.
"""
