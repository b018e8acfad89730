"""MAPPO tests (a package, so that test_run / test_save_load do not clash with other algorithms' tests)."""
