"""Text shared by the tests that write small MyST chapters: the jupytext front matter every chapter opens with."""

FRONT_MATTER = """---
jupytext:
  text_representation:
    extension: .md
    format_name: myst
kernelspec:
  display_name: Python 3
  language: python
  name: python3
---
"""
