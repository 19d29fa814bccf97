"""schemathesis hooks for .ci/fuzz (loaded through SCHEMATHESIS_HOOKS).

One check the contract states outside JSON Schema: every error answer is a problem document
of the one shared `Problem` schema, so the schema cannot say which problem a response
carries. The contract does: the body's `status` is the response's status code (RFC 9457
section 3.1.2), and its `type` is the `x-problem-type` of the documented response.
"""

import schemathesis


@schemathesis.check
def problem_matches_its_response(ctx, response, case):
    """A problem+json body repeats the status code and carries its response's problem type."""
    content_type = (response.headers.get("content-type") or [""])[0]
    if content_type.split(";")[0].strip().lower() != "application/problem+json":
        return None
    try:
        body = response.json()
    except ValueError:
        raise AssertionError("a problem+json body that is not JSON") from None
    if not isinstance(body, dict):
        raise AssertionError(f"a problem+json body that is not an object: {body!r}")
    if body.get("status") != response.status_code:
        raise AssertionError(
            f"the problem's status {body.get('status')!r} is not the response's {response.status_code}"
        )
    documented = case.operation.responses.find_by_status_code(response.status_code)
    if documented is None:
        return None  # status_code_conformance reports an undocumented status
    expected = documented.definition.get("x-problem-type")
    if expected is not None and body.get("type") != expected:
        raise AssertionError(
            f"the problem's type {body.get('type')!r} is not {expected!r}, "
            f"the x-problem-type of the documented {response.status_code} response"
        )
    return True
