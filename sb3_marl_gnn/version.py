"""The library's version, in a module of its own so that any part can read it without importing the
package root (which imports the algorithms)."""

__version__ = "0.1.0"
