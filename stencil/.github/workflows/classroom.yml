# Public checks on every push: the grader's checks, run on this repository, with the feedback
# report attached to the run (Actions > the run > Artifacts > feedback). The course tools come
# from the wheel in tools/, so nothing else needs to be set up.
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
          cache: pip
          cache-dependency-path: tools/*.whl
      - name: Install the course tools and the sandbox
        run: |
          sudo apt-get update && sudo apt-get install -y bubblewrap
          python -m pip install tools/pidrone_ukf-*.whl
      - name: Let the sandbox create user namespaces
        # Ubuntu 24.04 runners restrict unprivileged user namespaces with AppArmor, and
        # bubblewrap, the grader's sandbox, needs them; kernels without the setting skip it.
        run: |
          if sysctl -n kernel.apparmor_restrict_unprivileged_userns >/dev/null 2>&1; then
            sudo sysctl -w kernel.apparmor_restrict_unprivileged_userns=0
          fi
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
