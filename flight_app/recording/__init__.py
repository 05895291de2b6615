"""The flight recording: one MCAP file per flight. ``writer`` (the flight recorder and its payload
builders), ``schemas`` (the JSON Schemas of the app's own channels), ``reader`` (reading a file back,
damage reported) and ``replay`` (map -> STMR and the decisions again from a recording)."""
