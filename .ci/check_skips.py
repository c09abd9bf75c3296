"""CI: the new user's run skipped exactly the tests that need the BOP models, and those pass.

    python .ci/check_skips.py NEW_USER.xml WITH_MODELS.xml

Reads the two JUnit XML files of ``.ci/run``: the README's ``pytest`` without the models, and
``pytest -m bop_models`` with them. Fails (exit 1, naming the tests) unless the first run skipped
at least one test for want of the models, the second ran exactly those tests, and none of them
was skipped or failed there. Prints the other skips of the first run with their reasons, and a
closing line ``ci: N passed, N failed, N skipped`` over both runs.
"""

import sys
import xml.etree.ElementTree as ET

MODELS_REASON = "needs the BOP object models"  # conftest.SKIP_REASON starts so


def _cases(path):
    """``{test id: (outcome, message)}``, outcome one of passed / skipped / failed."""
    cases = {}
    for case in ET.parse(path).iter("testcase"):
        outcome, message = "passed", ""
        for child in case:
            if child.tag == "skipped":
                outcome, message = "skipped", child.get("message", "")
            elif child.tag in ("failure", "error"):
                outcome, message = "failed", child.get("message", "")
        cases[f"{case.get('classname')}::{case.get('name')}"] = (outcome, message)
    return cases


def main(new_user_xml, with_models_xml):
    new_user, with_models = _cases(new_user_xml), _cases(with_models_xml)
    for_models = {t for t, (o, m) in new_user.items() if o == "skipped" and MODELS_REASON in m}
    other = {t: m for t, (o, m) in new_user.items() if o == "skipped" and t not in for_models}
    problems = []
    if not for_models:
        problems.append("the new user's run skipped no test for want of the BOP models")
    if missing := sorted(for_models - set(with_models)):
        problems.append(f"skipped without the models, not run with them: {missing}")
    if extra := sorted(set(with_models) - for_models):
        problems.append(f"need the models (-m bop_models) but ran without them: {extra}")
    if bad := sorted(t for t, (o, _) in with_models.items() if o != "passed"):
        problems.append(f"skipped or failed with the models: {bad}")
    print(f"ci: {len(for_models)} tests skipped without the BOP models, all run with them")
    for test, message in sorted(other.items()):
        print(f"ci: also skipped without the models: {test} ({message})")
    for problem in problems:
        print(f"ci: FAILED: {problem}", file=sys.stderr)
    outcomes = [o for t, (o, _) in new_user.items() if t not in for_models] \
        + [o for o, _ in with_models.values()]
    print(f"ci: {outcomes.count('passed')} passed, {outcomes.count('failed')} failed, "
          f"{outcomes.count('skipped')} skipped")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
