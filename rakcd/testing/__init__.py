"""Test and demonstration helpers: they spawn processes, so the daemon never imports them.

:mod:`rakcd.testing.testbed` brings up a bench (sim-puma on a kernel pty and rakcd driving it, in
a temporary directory). Its users are the tests, ``rakc demo`` and the ``bench/`` scripts; no
module of ``rakcd.daemon``, the core or ``protocol`` imports this package.
"""
