# Public checks on every push: the grader's checks, run on this repository, with the feedback
# report attached to the run. Set COURSE_TOOLS to the course repository (Settings > Variables).
name: public checks
on:
  push:
  workflow_dispatch:
permissions:
  contents: read
jobs:
  check:
    runs-on: ubuntu-latest
    timeout-minutes: 15
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install the course tools and the sandbox
        run: |
          sudo apt-get update && sudo apt-get install -y bubblewrap
          python -m pip install "pidrone-ukf @ git+${{ vars.COURSE_TOOLS }}"
      - name: Grade
        run: pidrone grade . --results results.json --report-dir feedback
      - name: Show the score
        if: always()
        run: python -c "import json; r = json.load(open('results.json')); print(r['score'], '/ 100'); [print(t['name'], t['score'], '/', t['max_score']) for t in r['tests']]"
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: feedback
          path: |
            results.json
            feedback/
