"""Looking at the result: per-sequence previews (MP4 + contact sheet) and the job's HTML report."""
