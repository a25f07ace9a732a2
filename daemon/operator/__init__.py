"""The operator interface (docs/operator-api.md): the protocol's payloads and their validation
(`schema`), the job verbs and the work cycle (`work`), the product model's queries
(`queries`), the operator's intent and deadman as the tick reads them (`inbox`), the telemetry
sample (`telemetry`), Zenoh sessions and the key space (`session`), the daemon's side on Zenoh
(`server`), the operators' (`client`, and the demo's scripted operator on it, `job_client`),
and the scripted joint-space moves of ``backhoe run --moves`` (`script`)."""
