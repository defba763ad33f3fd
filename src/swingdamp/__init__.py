"""swingdamp: identify a multirotor carrying a cable-suspended payload and damp its swing.

The folders are the pipeline (docs/architecture.md): plan -> link -> flights -> fit -> design ->
report, run by mission.py; sim/ is the built-in plant, which the product never imports.
"""
