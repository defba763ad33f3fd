"""The flight plan: its schema and validation (flight_plan.py), the step schedule in vehicle time."""
