"""MCAP bags: reader, writer, the recorder and player nodes, answers read back from a bag."""
