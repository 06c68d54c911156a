"""Reference implementations the tests compare the package with (not part of the package)."""
