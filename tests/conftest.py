"""Test configuration: property tests are derandomised, so every run of the suite is the same run."""

from hypothesis import settings

settings.register_profile("cnpc", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("cnpc")
