# `dagster dev -w workspace.yaml` (or `howto3d ui --data DATA --store STORE`, which sets the
# HOWTO3D_DATA / HOWTO3D_STORE / DAGSTER_HOME environment for you).
load_from:
  - python_module:
      module_name: assets.location
      attribute: defs
