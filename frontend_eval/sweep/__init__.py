"""The ablation sweep of ``frontend-eval run``: plan the work (sources × sequences × methods × settings × snippet
batches), run it (batched through the front-end, optionally in worker processes), keep every finished batch on disk
as it finishes (so a killed run resumes), and score every snippet.

Modules: ``plan`` (what to run, validated up front), ``metrics`` (one snippet's row of snippets.csv),
``execute`` (one unit of work), ``layout`` (the name of every file of a RUN folder), ``store`` (the RUN folder
written: parts, merge, resume), ``manifest`` (its checksums and status), ``lock`` (one process at a time),
``fingerprint`` (the inputs a resume must match), ``embedded`` (the built-in synthetic street and room sets),
``sweep`` (the whole command). Progress and status go to ``logging`` (one logger per module); the CLI decides
what reaches the terminal."""
