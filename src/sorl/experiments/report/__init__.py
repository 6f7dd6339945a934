"""How the results read: the report's tables, figures and clips, and the report itself."""
