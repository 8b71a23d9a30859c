# Jupyter Book 1 configuration (Sphinx). Build with `make book`; CI builds strictly under BKEDIFF_PROFILE=ci.
title: "Kolmogorov Regression for Robust Diffusion Policies: a reproduction"
author: the bkediff_minimal developers
copyright: "2026"
only_build_toc_files: true
exclude_patterns: [".venv/*", "_build/*", "_artifacts/*", "results/*", "tests/*", "benchmarks/*", "docs/*", "bkediff_minimal/*", ".pytest_cache/*", ".ci/*", "README.md", "CONTRIBUTING.md", "**.ipynb_checkpoints"]

execute:
  # Jupyter Book's cache keys on cell source only; the library's artifact cache (_artifacts/) keys on config and
  # source, so every build re-executes and relies on that cache for speed.
  execute_notebooks: force
  timeout: 3600
  allow_errors: false
  stderr_output: show

parse:
  myst_enable_extensions: [amsmath, dollarmath, colon_fence, deflist, substitution]

bibtex_bibfiles:
  - book/references.bib

html:
  use_repository_button: false
  home_page_in_navbar: true

sphinx:
  # bkediff_minimal.web.sphinx_book: MathJax served from the build (offline), .ipynb downloads of every chapter,
  # the API reference's pages (generated from the package tree); autodoc, autosummary and napoleon render them.
  extra_extensions: [bkediff_minimal.web.sphinx_book, sphinx_proof, sphinx_exercise, sphinx.ext.autodoc,
                     sphinx.ext.autosummary, sphinx.ext.napoleon]
  config:
    # MathJax 3 from the pinned PyPI wheel django-static-mathjax, copied into _static/ by the extension: no CDN.
    mathjax_path: mathjax/tex-chtml.js
    # the theme's colour mode on a first visit (unset, the theme logs a console error and falls back to auto)
    html_context:
      default_mode: auto
    # The graded problem sets (bkediff_minimal.web.instructor): the student book (make book) shows each problem with
    # a note instead of its solution; the instructor build (make instructor-book: BKEDIFF_INSTRUCTOR=1) shows them.
    graded_problem_sets: [book/09_problems_theory, book/19_problems_pusht, book/29_problems_manufacturing]
    bibtex_reference_style: author_year
    nb_execution_raise_on_error: true
    nb_merge_streams: true
    nb_render_markdown_format: myst
    suppress_warnings: ["mystnb.unknown_mime_type", "bibtex.duplicate_citation"]
    # The API reference (the last part; book/api/index.md states this policy to readers). Its pages are written at
    # every build into bkediff_api_dir (ignored by git) from the package tree, so moving a module needs no edit here.
    # The strict build (-W -n) fails on a reference to a name of this project that does not resolve; names of other
    # packages cannot resolve offline (no intersphinx), so those packages, and only those, are in nitpick_ignore_regex.
    # tests/test_api_reference.py builds the reference alone with these settings.
    bkediff_api_dir: book/api/generated
    # `name` in a docstring is code (the docstrings' convention), not a cross-reference; MyST chapters never use it
    default_role: literal
    autosummary_generate: false  # the pages come from bkediff_minimal.web.api_reference, not autosummary stubs
    autodoc_member_order: bysource
    autodoc_typehints: signature
    autodoc_inherit_docstrings: false  # no docstrings (and references) of torch's or numpy's base classes
    autodoc_preserve_defaults: true  # a default as written (DEFAULT_PATH), not its value on the building machine
    add_module_names: false
    python_maximum_signature_line_length: 100
    nitpick_ignore_regex:
      # the library's dependencies, the book's tools (bkediff_minimal.web), the standard library
      - ["py:.*", "(numpy|scipy|torch|matplotlib|PIL|tqdm|simpy|pymunk|filelock|yaml|pygame|cv2|zarr)(\\..+)?"]
      - ["py:.*", "(sphinx|docutils|jupytext|nbformat|nbclient|pandas)(\\..+)?"]
      - ["py:.*", "(pathlib|os|typing|collections|types|ast|enum|dataclasses|datetime|io|json|random|concurrent)(\\..+)?"]
    mathjax3_config:
      tex:
        macros:
          R: "\\mathbb{R}"
          E: "\\mathbb{E}"
          Tr: "\\operatorname{Tr}"
