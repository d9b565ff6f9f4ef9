"""The ablation sweep of ``frontend-eval run``: plan the work (sources × sequences × methods × settings × snippet
batches), run it (batched through the front-end, optionally in worker processes), keep every finished batch on disk
as it finishes (so a killed run resumes), and score every snippet.

Modules: ``plan`` (what to run, validated up front), ``metrics`` (one snippet's row of snippets.csv),
``execute`` (one unit of work), ``store`` (the RUN folder: parts, merge, resume), ``embedded`` (the built-in
synthetic street and room sets), ``sweep`` (the whole command)."""
