"""The planner's TOML configuration → the settings of every layer (:func:`load_config`).

:mod:`~cpgplan.config.spec` is the small schema language, :mod:`~cpgplan.config.schema` the
schema itself, :mod:`~cpgplan.config.load` the loading and :mod:`~cpgplan.config.zones` the
airspace sections (domain, zones, zone files, queries).
"""

from cpgplan.config.load import NamedQuery, PlannerConfig, load_config, read_toml, soft_zones_file, tomllib

__all__ = ["NamedQuery", "PlannerConfig", "load_config", "read_toml", "soft_zones_file", "tomllib"]
