"""`railc-hil web`: the live web view of a fleet (server.py, hub.py; the page in static/)."""
