"""One module per schema revision, oldest first: 0001 is the schema of the pre-Alembic
server/history.py; a file written by it is stamped 0001 and upgraded from there."""
