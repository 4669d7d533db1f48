"""The station PC: aggregation, connectivity, growth advice, dashboard, figures (reads only)."""
