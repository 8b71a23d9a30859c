# Table of contents. Chapter files sort in reading order (Sphinx executes them in that order, and the report
# chapter, last, renders what the others recorded).
format: jb-book
root: book/00_intro
parts:
  - caption: The course
    chapters:
      - file: book/course_plan
      - file: book/prerequisites
      - file: book/notation
      - file: book/glossary
  - caption: Theory
    chapters:
      - file: book/01_gaussian_measures
      - file: book/02_mercer_spectra
      - file: book/03_ou_modes
      - file: book/03a_equivalence
      - file: book/03b_score
      - file: book/04_substitutions
      - file: book/05_kolmogorov_residual
      - file: book/05a_girsanov_bound
      - file: book/06_resolution
      - file: book/09_problems_theory
  - caption: PushT
    chapters:
      - file: book/10_pusht_benchmark
      - file: book/11_pusht_training
      - file: book/12_pusht_residual
      - file: book/13_pusht_cm_failure
      - file: book/14_pusht_vision
      - file: book/19_problems_pusht
  - caption: Manufacturing
    chapters:
      - file: book/20_conwip_line
      - file: book/21_wip_forecasting
      - file: book/22_bottleneck_detection
      - file: book/23_hj_dispatch
      - file: book/29_problems_manufacturing
  # One slide outline per week of the course plan (plain pages, nothing to execute). A glob, not `file:` entries:
  # the toc walkers (experiments.chapter.book_chapters) read every `file:` as a chapter book/<stem>.md.
  - caption: Slides
    chapters:
      - glob: book/slides/week*
  - caption: Reproduction
    chapters:
      - file: book/90_report
  # Generated from the docstrings (bkediff_minimal.web.api_reference writes book/api/generated/ at every build: one
  # page per top-level subpackage). Globs, not `file:` entries: the toc walkers (experiments.chapter.book_chapters)
  # read every `file:` as a chapter book/<stem>.md and the report as the last one.
  - caption: API reference
    chapters:
      - glob: book/api/index
      - glob: book/api/generated/*
