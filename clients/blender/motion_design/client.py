"""HTTP to the motion-design server, with the standard library's urllib:
the asynchronous job routes (submit, poll, cancel). Every failure becomes a
ServiceError whose message says what went wrong in words an animator can
act on; a refused job keeps its problem document (RFC 9457) for job.py to
translate back to frames."""

import json
import urllib.error
import urllib.request

# The job states after which a job no longer changes.
FINISHED = ("succeeded", "failed", "cancelled")


class ServiceError(Exception):
    def __init__(self, message, problem=None):
        super().__init__(message)
        self.problem = problem


class Client:
    def __init__(self, url, token="", timeout=10.0):
        self.url = url.rstrip("/")
        self.token = token.strip()
        self.timeout = timeout

    def submit(self, job):
        """Queues the job; its status document (with its id)."""
        return self._request("POST", "/v1/jobs", job)

    def status(self, job_id):
        return self._request("GET", f"/v1/jobs/{job_id}")

    def cancel(self, job_id):
        return self._request("POST", f"/v1/jobs/{job_id}/cancel")

    def _request(self, method, path, document=None):
        headers = {"Accept": "application/json"}
        data = None
        if document is not None:
            data = json.dumps(document).encode()
            headers["Content-Type"] = "application/json"
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        request = urllib.request.Request(self.url + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as response:
                return json.load(response)
        except urllib.error.HTTPError as error:
            raise _refusal(error) from None
        except (urllib.error.URLError, OSError) as error:
            reason = getattr(error, "reason", error)
            raise ServiceError(f"cannot reach the motion-design server at {self.url}: {reason}") from None
        except ValueError:
            raise ServiceError(
                f"{self.url}{path} did not answer with JSON: is it a motion-design server?"
            ) from None


def _refusal(error):
    """The ServiceError of an HTTP error answer: its problem document's
    detail when there is one."""
    try:
        problem = json.loads(error.read().decode())
    except (ValueError, OSError):
        problem = None
    if not isinstance(problem, dict) or "detail" not in problem:
        return ServiceError(f"the server answered {error.code} {error.reason}")
    if error.code == 401:
        return ServiceError(
            f"the server wants a valid bearer token (401; set Token): {problem['detail']}", problem
        )
    return ServiceError(f"the server answered {error.code}: {problem['detail']}", problem)
