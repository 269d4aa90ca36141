"""The compiled twin of the controller's cycle and of ``rakc sim``'s whole run: C kernels built at
install (rakcd/compiled/_kernels.c), held to the numpy reference of :mod:`rakcd.core` to 1e-9 by the tests."""
