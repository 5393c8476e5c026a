"""Field tools that run beside the flight program, on the drone or a laptop: dry-run on a video, recording
and replay, flight-log plots. They use the flight's own code and never the simulator or torch."""
