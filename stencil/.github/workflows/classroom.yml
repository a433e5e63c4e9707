# Public checks on every push: the same canned scenarios the grader replays, with the feedback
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
      - name: Install the course tools
        run: python -m pip install "pidrone-ukf @ git+${{ vars.COURSE_TOOLS }}"
      - name: Replay a canned flight through the filter
        run: |
          pidrone simulate --profile up-down --duration 20 --seed 1 --out up-down.lcmlog
          pidrone replay up-down.lcmlog \
            --student state_estimators/student_state_estimator_ukf_2d.py \
            --summary summary.json --plot replay.png
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: public-checks
          path: |
            summary.json
            replay.png
