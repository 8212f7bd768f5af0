asyncapi: 3.0.0
info:
  title: intersection-manager roadside unit (rsu serve), WebSocket channels
  version: 0.1.0
  description: |
    Written by hand as the contract; the integration tests validate every message they see
    against these schemas. Every message is a JSON text frame with a `type`. Schemas shared with
    REST are referenced from openapi.yaml.

    Vehicle-side rule every client follows: past `valid_until_ms` of its last decision without a
    newer one, brake to stop before the conflict zone; if already inside it, keep speed and
    leave.

    Close codes: 1000 after `bye`; 1001 server shutting down; 1002 a protocol violation
    (unmasked frame, reserved opcode or bits, bad fragmentation); 1007 a text message that is
    not UTF-8; 1008 after `server.max_consecutive_errors` invalid messages in a row, more
    messages than `server.ws_max_messages_per_s` allows (burst `server.ws_message_burst`), a ping
    unanswered for `server.ws_pong_timeout_ms` (the server pings every
    `server.ws_ping_interval_ms`; any frame from the peer counts as an answer), or an expired
    vehicle JWT; 1009 a message over `server.max_frame_bytes`; 4000 the vehicle was removed
    (operator, or no report for `tick.drop_after_ms`). After its close frame the server reads
    on until the peer's close (at most `server.ws_send_timeout_ms`).

    Slow readers: every send is bounded by `server.ws_send_timeout_ms`. A vehicle socket whose
    send does not finish in time is dropped (no close frame: the peer is not reading). A monitor
    is sent `lagged` when it fell `server.monitor_queue_frames` behind (it skips to the newest),
    and when a send does not finish in time it is sent a last `lagged` (as far as its buffers
    take it, within the same timeout) and dropped.
servers:
  local:
    host: 127.0.0.1:8080
    protocol: ws
channels:
  vehicle:
    address: /v1/ws
    description: |
      One vehicle per socket. The first accepted `state` binds the socket to its vehicle_id; a
      `state` for any other id is refused (`error`, code vehicle_mismatch) and changes nothing.
      Authentication (when credentials are configured): `Authorization: Bearer <token>` on the
      upgrade request: a static vehicle token, or a vehicle JWT, whose socket may then only
      carry `state` for the token's `sub` (`error` wrong_vehicle, status 403, otherwise) and
      only until its `exp` (`error` unauthorized, status 401, then close 1008).
    messages:
      state: {$ref: "#/components/messages/state"}
      bye: {$ref: "#/components/messages/bye"}
      welcome: {$ref: "#/components/messages/welcome"}
      decision: {$ref: "#/components/messages/decision"}
      error: {$ref: "#/components/messages/error"}
  monitor:
    address: /v1/ws/monitor
    description: read-only; one `tick` frame per tick; `lagged` when a slow reader skipped frames
    messages:
      welcome: {$ref: "#/components/messages/welcome"}
      tick: {$ref: "#/components/messages/tick"}
      lagged: {$ref: "#/components/messages/lagged"}
operations:
  sendState:
    action: receive
    channel: {$ref: "#/channels/vehicle"}
    messages:
      - $ref: "#/channels/vehicle/messages/state"
      - $ref: "#/channels/vehicle/messages/bye"
  sendDecisions:
    action: send
    channel: {$ref: "#/channels/vehicle"}
    messages:
      - $ref: "#/channels/vehicle/messages/welcome"
      - $ref: "#/channels/vehicle/messages/decision"
      - $ref: "#/channels/vehicle/messages/error"
  sendFrames:
    action: send
    channel: {$ref: "#/channels/monitor"}
    messages:
      - $ref: "#/channels/monitor/messages/welcome"
      - $ref: "#/channels/monitor/messages/tick"
      - $ref: "#/channels/monitor/messages/lagged"
components:
  messages:
    state:
      summary: a vehicle's state report (the REST body, with type and vehicle_id required)
      payload:
        allOf:
          - $ref: "openapi.yaml#/components/schemas/StateReport"
          - type: object
            required: [type, vehicle_id]
    bye:
      summary: the vehicle leaves; the server removes it and closes with 1000
      payload:
        type: object
        required: [type]
        properties:
          type: {const: bye}
        additionalProperties: false
    welcome:
      summary: first message on every socket
      payload:
        type: object
        required: [type, protocol, channel, server_time_ms, tick_period_ms, decision_validity_ticks, mode, max_frame_bytes]
        properties:
          type: {const: welcome}
          protocol: {const: rsu-v1}
          channel: {type: string, enum: [vehicle, monitor]}
          server_time_ms: {type: integer}
          tick_period_ms: {type: integer}
          decision_validity_ticks: {type: integer}
          mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
          max_frame_bytes: {type: integer}
        additionalProperties: false
    decision:
      summary: the vehicle's decision, once per tick
      payload: {$ref: "openapi.yaml#/components/schemas/Decision"}
    error:
      summary: a refused message; nothing changed
      payload:
        type: object
        required: [type, code, status, detail]
        properties:
          type: {const: error}
          code: {type: string, description: "as the Problem codes of openapi.yaml, plus unsupported_frame"}
          status: {type: integer, description: the HTTP status the same refusal has over REST}
          detail: {type: string}
          field: {type: string}
          seq: {type: integer, description: seq of the refused report, when readable}
        additionalProperties: false
    tick:
      summary: one tick of the whole intersection
      payload:
        type: object
        required: [type, tick, issued_at_ms, mode, solve_ms, snapshot, decisions, report, error]
        properties:
          type: {const: tick}
          tick: {type: integer}
          issued_at_ms: {type: integer}
          mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
          solve_ms: {type: number}
          snapshot:
            type: object
            description: exactly what the engine received (reports dead-reckoned to the tick instant)
            required: [tick, vehicles]
            properties:
              tick: {type: integer}
              vehicles:
                type: array
                items:
                  type: object
                  required: [id, route, x_m, y_m, heading_rad, speed_mps, accel_mps2, steer_rad, kappa, length_m, width_m, report_age_ms, ghost]
                  properties:
                    id: {type: string}
                    route: {type: string}
                    x_m: {type: number}
                    y_m: {type: number}
                    heading_rad: {type: number}
                    speed_mps: {type: number}
                    accel_mps2: {type: number}
                    steer_rad: {type: number}
                    kappa: {type: number}
                    length_m: {type: ["null", number]}
                    width_m: {type: ["null", number]}
                    report_age_ms: {type: number}
                    ghost: {type: boolean, description: "a silent vehicle kept as a standing obstacle (tick.ghost_keep_ms); its state is where the RSU keeps it, not a report"}
                  additionalProperties: false
          decisions:
            type: array
            items: {$ref: "openapi.yaml#/components/schemas/Decision"}
          report:
            description: the engine's TickReport (solver work, fallbacks, gates); null when the engine refused the snapshot
            type: ["null", object]
          error: {type: ["null", string]}
        additionalProperties: false
    lagged:
      summary: this monitor fell behind and skipped frames (oldest dropped)
      payload:
        type: object
        required: [type, skipped]
        properties:
          type: {const: lagged}
          skipped: {type: integer, minimum: 1}
        additionalProperties: false
