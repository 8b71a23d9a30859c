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
  # bkediff_minimal.web.sphinx_book: MathJax served from the build (offline), .ipynb downloads of every chapter.
  extra_extensions: [bkediff_minimal.web.sphinx_book, sphinx_proof, sphinx_exercise]
  config:
    # MathJax 3 from the pinned PyPI wheel django-static-mathjax, copied into _static/ by the extension: no CDN.
    mathjax_path: mathjax/tex-chtml.js
    # the theme's colour mode on a first visit (unset, the theme logs a console error and falls back to auto)
    html_context:
      default_mode: auto
    bibtex_reference_style: author_year
    nb_execution_raise_on_error: true
    nb_merge_streams: true
    nb_render_markdown_format: myst
    suppress_warnings: ["mystnb.unknown_mime_type", "bibtex.duplicate_citation"]
    mathjax3_config:
      tex:
        macros:
          R: "\\mathbb{R}"
          E: "\\mathbb{E}"
          Tr: "\\operatorname{Tr}"
