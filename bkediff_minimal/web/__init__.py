"""What the rendered book needs beyond Jupyter Book: the Sphinx extension `sphinx_book` (MathJax served from the
build, notebook downloads) and the browser check of the built site (`browser_check`)."""
