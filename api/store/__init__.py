"""The control center's store: the database (engine, tables, migrations-free schema), the mission
rows and their events (``crud``), the read cache of public views, and the mission store that the
closed loop writes through. Nothing here knows HTTP or MAVLink."""
