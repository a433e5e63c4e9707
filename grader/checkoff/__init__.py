"""The check-off on a real flight: a student's filter judged without ground truth, from its
innovations (NIS), beside the reference filter and by its liveness."""
