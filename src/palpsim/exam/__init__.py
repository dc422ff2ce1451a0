"""Training exams: scores, generated cases, simulated trainees and the history."""
