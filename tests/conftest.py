"""Cross-package tests: tests/data holds the sample recordings (see its PROVENANCE.md), not tests."""

collect_ignore = ['data']
