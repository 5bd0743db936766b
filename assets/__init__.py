"""The shipped assets (robot, tactile table, benchmark pairs, reference checkpoint), installed
as the package `cw_assets` so that `cw_server.paths` finds them through importlib.resources
in a checkout and in an installed wheel alike. It holds no code."""
