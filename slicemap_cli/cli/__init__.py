"""The ``slicemap`` command line: a thin click layer over the library.

A command module declares its options without importing the library (numpy and what it pulls
in): the library is imported inside the functions that run the command, and the values its
options need at declaration time come from ``effects.defaults`` or, where their module loads
numpy, are written in the command module (tests/test_cli_startup.py keeps them equal to the
library's and checks that every ``--help`` loads none of the heavy modules).
"""
