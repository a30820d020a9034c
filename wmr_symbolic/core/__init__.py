"""Shared helpers every layer may use: exceptions, checks, TOML reading, generated artifacts,
progress reporting.

``core`` imports nothing else from the package.  See ``docs/design.md`` for the layers.
"""
