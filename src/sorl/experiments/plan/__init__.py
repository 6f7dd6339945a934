"""What a grid trains: the grid file's schema, the recipes it includes, and the runs it plans
(content-addressed run ids, the plan hash)."""
