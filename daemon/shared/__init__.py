"""The layer the controller and the simulator share: what both must agree on, and nothing of
either's runtime.

- `errors`: the project's error tree (`BackhoeError`, `ConfigError`).
- `settings_schema`: the schema machinery (typed keys with units and bounds, every error
  reported at once, loaders testable from a string).
- `settings`: the machine file and the site file, read through that schema;
  `cycle_settings` and `service_settings` are two of its tables.
- `geometry`: kinematics, site and body frames, geodesy, the terrain and design polylines,
  the truck's description (`geometry.truck`).
- `soil`: seed Table 2, the classes of workability and their dipper coefficient K_d.
- `product_model`: design and terrain surfaces, sections, volumes, as-built records.

Nothing here imports asyncio, python-can, Zenoh or any other part of `daemon` or `sim`, not
even inside a function: the import contracts in pyproject.toml hold it so. The simulator
imports the daemon's package only here.
"""
