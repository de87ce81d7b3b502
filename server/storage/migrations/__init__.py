"""Alembic migrations of the icpg database (env.py, script.py.mako, versions/): shipped as
package data so an installed `icpg` can upgrade a database without the source tree."""
