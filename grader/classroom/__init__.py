"""A whole classroom: batch grading (``batch``), the roster and its repositories (``roster``,
``gitfetch``), deadlines, the gradebook, the summary, a student's history, the Gradescope
bundle (``gradescope``) and progress on the console."""
