# No experiment logger (metrics still go to the progress bar and the results table).
