"""What a student reads: the report (HTML, Markdown, Gradescope's results) and its figures."""
