"""The bus contract (../shared/ICD.md, dbc/adcs.dbc) in code: CRC, records, DBC layouts, the
compiled codec and the receiver."""
