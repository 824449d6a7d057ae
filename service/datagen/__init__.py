"""The data engine: HD maps and the synthetic renderer turned into training data and
simulated drives (the map catalogue and its reserved evaluation maps, stretch sampling, the
stretch bank, the drive simulator, frames and labels on disk). Imported by the commands;
never by the HTTP app or batch correction."""
