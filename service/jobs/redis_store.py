"""The job store on Redis: one hash per job, an index per owner, idempotency keys with a TTL.

Keys (with the prefix P, `mate` by default):
  P:job:<id>             hash: the flat JobRecord
  P:owner:<owner>        sorted set: the owner's job ids by creation time
  P:idem:<owner>:<hash>  string: the job id an Idempotency-Key made (expires with the retention time)
  P:state:queued|running sets: the ids in that status (queue depth, /metrics)
  P:finished             hash: status -> jobs that ended so
  P:sweep                sorted set: id -> when its artefacts expire
  P:workers              sorted set: worker name -> last heartbeat;  P:worker_queues  hash: name -> JSON list
  P:stages               hash: <stage>:count, <stage>:sum, <stage>:le:<bound> (the stage-duration histogram)

Status changes and creation are Lua scripts, so a cancel racing a worker's start can never both win.
"""

from __future__ import annotations

import json
from typing import Any

import redis
import redis.asyncio

from service.jobs.record import JobRecord
from service.jobs.store import STAGE_BUCKETS, QueueFull, StageStats, WorkerBeat, stage_stats_from_flat
from service.schemas import JobStatus

_CREATE = """
-- KEYS: job, idem ('' for none), queued set, owner index.  ARGV: limit, idem ttl, id, created_at, field/value...
if KEYS[2] ~= '' then
  local existing = redis.call('GET', KEYS[2])
  if existing then return {'existing', existing} end
end
if redis.call('SCARD', KEYS[3]) >= tonumber(ARGV[1]) then return {'full', ''} end
local fields = {}
for i = 5, #ARGV do fields[#fields + 1] = ARGV[i] end
redis.call('HSET', KEYS[1], unpack(fields))
redis.call('SADD', KEYS[3], ARGV[3])
redis.call('ZADD', KEYS[4], ARGV[4], ARGV[3])
if KEYS[2] ~= '' then redis.call('SET', KEYS[2], ARGV[3], 'EX', tonumber(ARGV[2])) end
return {'created', ARGV[3]}
"""

_TRANSITION = """
-- KEYS: job.  ARGV: prefix, id, to, allowed (comma list), field/value...
local current = redis.call('HGET', KEYS[1], 'status')
if not current then return 0 end
local ok = false
for s in string.gmatch(ARGV[4], '[^,]+') do if s == current then ok = true end end
if not ok then return 0 end
local fields = {'status', ARGV[3]}
for i = 5, #ARGV do fields[#fields + 1] = ARGV[i] end
redis.call('HSET', KEYS[1], unpack(fields))
if current ~= ARGV[3] then
  redis.call('SREM', ARGV[1] .. ':state:' .. current, ARGV[2])
  if ARGV[3] == 'queued' or ARGV[3] == 'running' then
    redis.call('SADD', ARGV[1] .. ':state:' .. ARGV[3], ARGV[2])
  else
    redis.call('HINCRBY', ARGV[1] .. ':finished', ARGV[3], 1)
  end
end
return 1
"""

_UPDATE = """
-- KEYS: job.  ARGV: field/value...   (only an existing job: a removed one stays removed)
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
redis.call('HSET', KEYS[1], unpack(ARGV))
return 1
"""

_DELIVER = """
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
return redis.call('HINCRBY', KEYS[1], 'deliveries', 1)
"""


def _pairs(fields: dict[str, str]) -> list[str]:
    return [item for pair in fields.items() for item in pair]


class RedisJobStore:
    """JobStore on one Redis server (the broker's, or any other)."""

    def __init__(self, url: str, prefix: str = "mate") -> None:
        self.url = url
        self.redis = redis.Redis.from_url(url, decode_responses=True, socket_timeout=5, socket_connect_timeout=2)
        self._async: redis.asyncio.Redis | None = None  # made on first use, inside the gateway's event loop
        self.p = prefix
        self._create = self.redis.register_script(_CREATE)
        self._transition = self.redis.register_script(_TRANSITION)
        self._update = self.redis.register_script(_UPDATE)
        self._deliver = self.redis.register_script(_DELIVER)

    def _job(self, job_id: str) -> str:
        return f"{self.p}:job:{job_id}"

    def _idem(self, owner: str, key: str) -> str:
        return f"{self.p}:idem:{owner}:{key}"

    def ping(self) -> bool:
        try:
            return bool(self.redis.ping())
        except redis.RedisError:
            return False

    def create(
        self, record: JobRecord, idempotency_key: str | None, queue_limit: int, idempotency_ttl_s: int
    ) -> tuple[JobRecord, bool]:
        flat = record.to_flat()
        keys = [
            self._job(record.id),
            self._idem(record.owner, idempotency_key) if idempotency_key else "",
            f"{self.p}:state:queued",
            f"{self.p}:owner:{record.owner}",
        ]
        args: list[Any] = [queue_limit, idempotency_ttl_s, record.id, record.created_at, *_pairs(flat)]
        outcome, job_id = self._create(keys=keys, args=args)
        if outcome == "full":
            raise QueueFull()
        if outcome == "existing":
            existing = self.get(job_id)
            if existing is not None:
                return existing, False
            # The key outlived its job (removed by hand): forget it and create afresh.
            self.redis.delete(keys[1])
            return self.create(record, idempotency_key, queue_limit, idempotency_ttl_s)
        return record, True

    def find_idempotent(self, owner: str, idempotency_key: str) -> str | None:
        value = self.redis.get(self._idem(owner, idempotency_key))
        return str(value) if value else None

    def get(self, job_id: str) -> JobRecord | None:
        flat = self.redis.hgetall(self._job(job_id))
        return JobRecord.from_flat(flat) if flat else None  # type: ignore[arg-type]

    async def aget(self, job_id: str) -> JobRecord | None:
        if self._async is None:
            self._async = redis.asyncio.Redis.from_url(
                self.url, decode_responses=True, socket_timeout=5, socket_connect_timeout=2
            )
        flat = await self._async.hgetall(self._job(job_id))  # type: ignore[misc]
        return JobRecord.from_flat(flat) if flat else None  # type: ignore[arg-type]

    def transition(
        self, job_id: str, allowed: frozenset[JobStatus], to: JobStatus, fields: dict[str, str]
    ) -> JobRecord | None:
        allowed_list = ",".join(sorted(s.value for s in allowed))
        args = [self.p, job_id, to.value, allowed_list, *_pairs(fields)]
        if not self._transition(keys=[self._job(job_id)], args=args):
            return None
        return self.get(job_id)

    def update(self, job_id: str, fields: dict[str, str]) -> bool:
        return bool(self._update(keys=[self._job(job_id)], args=_pairs(fields)))

    def increment_deliveries(self, job_id: str) -> int:
        return int(self._deliver(keys=[self._job(job_id)]))

    def keep_until(self, job_id: str, sweep_at: float, purge_at: float) -> None:
        pipe = self.redis.pipeline()
        pipe.zadd(f"{self.p}:sweep", {job_id: sweep_at})
        pipe.expireat(self._job(job_id), int(purge_at) + 1)
        pipe.execute()

    def due_for_sweep(self, now: float, limit: int = 100) -> list[str]:
        return [str(x) for x in self.redis.zrangebyscore(f"{self.p}:sweep", "-inf", now, start=0, num=limit)]

    def swept(self, job_id: str) -> None:
        self.redis.zrem(f"{self.p}:sweep", job_id)

    def list_owner(self, owner: str, limit: int) -> list[JobRecord]:
        index = f"{self.p}:owner:{owner}"
        ids = [str(x) for x in self.redis.zrevrange(index, 0, limit - 1)]
        pipe = self.redis.pipeline()
        for job_id in ids:
            pipe.hgetall(self._job(job_id))
        records = []
        gone = []
        for job_id, flat in zip(ids, pipe.execute(), strict=True):
            if flat:
                records.append(JobRecord.from_flat(flat))
            else:
                gone.append(job_id)
        if gone:  # records past their purge time leave the index lazily
            self.redis.zrem(index, *gone)
        return records

    def counts(self) -> dict[JobStatus, int]:
        pipe = self.redis.pipeline()
        pipe.scard(f"{self.p}:state:queued")
        pipe.scard(f"{self.p}:state:running")
        pipe.hgetall(f"{self.p}:finished")
        queued, running, finished = pipe.execute()
        out = {JobStatus.queued: int(queued), JobStatus.running: int(running)}
        for status in (JobStatus.succeeded, JobStatus.failed, JobStatus.canceled):
            out[status] = int(finished.get(status.value, 0))
        return out

    def heartbeat(self, name: str, queues: list[str], now: float) -> None:
        pipe = self.redis.pipeline()
        pipe.zadd(f"{self.p}:workers", {name: now})
        pipe.hset(f"{self.p}:worker_queues", name, json.dumps(queues))
        pipe.execute()

    def forget_worker(self, name: str) -> None:
        pipe = self.redis.pipeline()
        pipe.zrem(f"{self.p}:workers", name)
        pipe.hdel(f"{self.p}:worker_queues", name)
        pipe.execute()

    def live_workers(self, now: float, max_age_s: float) -> list[WorkerBeat]:
        seen: list[tuple[str, float]] = self.redis.zrangebyscore(  # type: ignore[assignment]
            f"{self.p}:workers", now - max_age_s, "+inf", withscores=True
        )
        if not seen:
            return []
        queues = self.redis.hmget(f"{self.p}:worker_queues", [name for name, _ in seen])
        return [
            WorkerBeat(name=str(name), queues=json.loads(q) if q else [], seen_at=float(score))
            for (name, score), q in zip(seen, queues, strict=True)
        ]

    def record_stage(self, stage: str, seconds: float) -> None:
        key = f"{self.p}:stages"
        pipe = self.redis.pipeline()
        pipe.hincrby(key, f"{stage}:count", 1)
        pipe.hincrbyfloat(key, f"{stage}:sum", seconds)
        for bound in STAGE_BUCKETS:
            if seconds <= bound:
                pipe.hincrby(key, f"{stage}:le:{bound}", 1)
        pipe.execute()

    def stage_stats(self) -> dict[str, StageStats]:
        raw: dict[str, str] = self.redis.hgetall(f"{self.p}:stages")  # type: ignore[assignment]
        return stage_stats_from_flat(raw)

    def close(self) -> None:
        self.redis.close()
