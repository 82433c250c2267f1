# A pull request that files a result under leaderboard/<spec>/<name>/ is checked without its model: every
# episode is replayed from its recorded actions (scripts/check_result.sh). Label the pull request "partial"
# to file a result of part of a spec.
name: check filed results
on:
  pull_request:
    paths: ["leaderboard/**"]
jobs:
  check:
    runs-on: ubuntu-latest
    timeout-minutes: 120
    steps:
      - uses: actions/checkout@v4
        with: {fetch-depth: 0}
      - uses: actions/setup-python@v5
        with: {python-version: "3.11"}
      - name: set up
        run: sudo bash scripts/setup.sh && sudo chown -R "$USER" .venv
      - name: check each result the pull request adds or changes
        env:
          BASE: ${{ github.event.pull_request.base.sha }}
          PARTIAL: ${{ contains(github.event.pull_request.labels.*.name, 'partial') && '--partial' || '' }}
        run: |
          folders=$(git diff --name-only "$BASE" HEAD -- leaderboard | grep -v '^leaderboard/reported/' \
                    | cut -d/ -f1-3 | sort -u)
          [ -n "$folders" ] || { echo "no result folder changed"; exit 0; }
          for folder in $folders; do
            [ -d "$folder" ] || { echo "$folder removed"; continue; }
            bash scripts/check_result.sh "$folder" --base "$BASE" $PARTIAL
          done
