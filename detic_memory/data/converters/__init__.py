"""Converters from other RGB-D episode layouts into the project's dataset format (see datasets/README.md)."""
