openapi: 3.1.0
info:
  title: intersection-manager roadside unit (rsu serve)
  version: 0.1.0
  description: |
    REST interface of the roadside daemon. Written by hand as the contract; the integration
    tests check that every route here exists and that every response they see validates against
    the schema given for its status. WebSocket messages are in asyncapi.yaml.

    Errors are `application/problem+json` (RFC 9457) with a stable `type`
    (`urn:intersection-manager:problem:<code>`), the same `code`, a human `detail`, and `field`
    when one field is at fault. 4xx are the client's mistakes; 5xx are the server's.

    Authentication: when `server.vehicle_tokens` or `server.vehicle_jwt_public_key_file` is set,
    vehicle endpoints need `Authorization: Bearer <token>`: a static vehicle token (the whole
    fleet), or a vehicle JWT (EdDSA, signed by the fleet operator; `sub` is the one vehicle id it
    may report for, `exp` required, `aud` checked when `server.vehicle_jwt_audience` is set). A
    report for another id than the JWT's `sub` is 403 `wrong_vehicle`; a missing, badly signed
    or expired token is 401. Operator actions need the admin token. With no credentials
    configured (loopback default) everything is open; with only `server.admin_token`, the
    vehicle endpoints are open and the operator actions need that token (401 without it).

    Transport: HTTP/1.1, over TLS when `server.tls_cert_file`/`server.tls_key_file` are set
    (then only TLS). A request header block over `server.max_header_bytes` is answered 431 (no
    body) and the connection closed; a header not complete within
    `server.header_read_timeout_ms`, or a connection idle for `server.idle_timeout_ms`, is
    closed without an answer; a body not complete within `server.body_read_timeout_ms` of its
    header is answered 408 `body_timeout` and the connection closed. Bytes that do not parse
    as HTTP/1.1 (a bad request or header line, a bad `Content-Length`) are answered 400 with no
    body, before any route is reached, and the connection closed. Connection limits (`max_connections`, `max_connections_per_peer`,
    `reserved_connections`) close a connection at accept, before any HTTP.
servers:
  - url: http://127.0.0.1:8080
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  schemas:
    Problem:
      type: object
      required: [type, title, status, detail, code]
      properties:
        type: {type: string, pattern: "^urn:intersection-manager:problem:[a-z_]+$"}
        title: {type: string}
        status: {type: integer, minimum: 400, maximum: 599}
        detail: {type: string}
        code:
          type: string
          enum: [malformed_json, invalid_field, invalid_vehicle_id, vehicle_mismatch, out_of_range,
                 unknown_route, invalid_state, off_route, wrong_heading, route_changed, time_went_back,
                 from_future, too_old, stale_seq, rate_limited,
                 too_many_vehicles, too_many_vehicles_from_peer, vehicle_taken, body_too_large, body_timeout, unsupported_media_type,
                 unauthorized, forbidden, not_found, method_not_allowed, no_decision_in_time,
                 shutting_down, too_many_monitors, wrong_vehicle, over_capacity, not_a_websocket,
                 upgrade_required]
        field: {type: string}
      additionalProperties: false
    Route:
      oneOf:
        - type: string
          description: a route id, e.g. M1-inside-left
        - type: object
          required: [entry, lane, movement]
          properties:
            entry: {type: string, examples: [M1]}
            lane: {type: string, examples: [inside]}
            movement: {type: string, enum: [left, straight, right]}
          additionalProperties: false
    StateReport:
      type: object
      description: >-
        A vehicle's state at sent_at_ms. Ranges are checked by the engine's own rules; the
        position and heading must match the declared route (422 off_route, wrong_heading), a
        route from another approach while still before the zone is refused (422 route_changed),
        and sent_at_ms may not go back while seq rises (422 time_went_back). A speed or position
        change the vehicle model cannot produce, or a footprint overlapping another vehicle's,
        is accepted but flagged implausible.
      required: [seq, sent_at_ms, x_m, y_m, heading_rad, speed_mps, accel_mps2, steer_rad, route]
      properties:
        type: {const: state}
        vehicle_id: {type: string, pattern: "^[A-Za-z0-9_.-]{1,64}$", description: "optional over HTTP (must equal the URL's), required over WS"}
        session: {type: [integer, "null"], minimum: 0, maximum: 9007199254740992, description: "the vehicle's session (a restart or a new trip); a new value restarts seq"}
        seq: {type: integer, minimum: 0, maximum: 9007199254740992, description: "increasing per vehicle within a session; a duplicate or older one is refused (409). A number with a zero fraction (2.0) is taken as an integer"}
        sent_at_ms: {type: integer, minimum: 0, description: "the vehicle's clock, Unix ms"}
        x_m: {type: number, minimum: -10000, maximum: 10000}
        y_m: {type: number, minimum: -10000, maximum: 10000}
        heading_rad: {type: number, minimum: -100, maximum: 100}
        speed_mps: {type: number, minimum: 0, maximum: 70}
        accel_mps2: {type: number, minimum: -20, maximum: 20}
        steer_rad: {type: number, minimum: -1.2, maximum: 1.2}
        route: {$ref: "#/components/schemas/Route"}
        kappa: {type: [number, "null"], minimum: -1, maximum: 1, description: aggressiveness, default 0}
        length_m: {type: [number, "null"], minimum: 1, maximum: 30}
        width_m: {type: [number, "null"], minimum: 0.5, maximum: 4}
      additionalProperties: false
    Decision:
      type: object
      required: [type, vehicle_id, tick, seq, issued_at_ms, valid_until_ms, server_time_ms,
                 accel_mps2, steer_rad, class, mode, player, participation, priority, fallback,
                 overridden, reasons, stale, implausible, leader, conflict_with, report_seq,
                 report_sent_at_ms]
      properties:
        type: {const: decision}
        vehicle_id: {type: string}
        tick: {type: integer, minimum: 1}
        seq: {type: integer, minimum: 1, description: per vehicle, increasing by one per decision}
        issued_at_ms: {type: integer, description: server clock, Unix ms, at the tick's decision instant}
        valid_until_ms: {type: integer, description: "issued_at_ms + tick.decision_validity_ticks periods; past it without a newer decision, brake to stop before the conflict zone (inside it: keep speed and leave)"}
        server_time_ms: {type: integer, description: server clock when the message was sent}
        accel_mps2: {type: number}
        steer_rad: {type: number}
        class: {type: string, enum: [RV, PV, OV]}
        mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
        player: {type: boolean}
        participation: {type: number, minimum: 0, maximum: 1}
        priority: {type: ["null", integer], minimum: 0, description: "place in the safety supervisor's priority order (0 goes first); null with the supervisor off"}
        fallback: {type: string, enum: [none, p_zero, noncooperative, safe_stop]}
        overridden: {type: boolean}
        reasons: {type: array, items: {type: string}}
        stale: {type: boolean}
        implausible: {type: boolean}
        leader: {type: ["null", string]}
        conflict_with: {type: ["null", string]}
        report_seq: {type: integer, description: seq of the report the decision was computed from}
        report_sent_at_ms: {type: integer}
      additionalProperties: false
    StateAnswer:
      type: object
      required: [vehicle_id, report_seq, implausible, decision]
      properties:
        vehicle_id: {type: string}
        report_seq: {type: integer}
        implausible: {type: boolean}
        decision:
          description: the vehicle's latest decision (with wait=next, the first computed from this report or a newer one); null before its first tick
          oneOf:
            - type: "null"
            - $ref: "#/components/schemas/Decision"
      additionalProperties: false
    Vehicle:
      type: object
      required: [vehicle_id, route, class, connected, stale, ghost, implausible, report_seq,
                 report_sent_at_ms, report_age_ms, reports_accepted, state, decision]
      properties:
        vehicle_id: {type: string}
        route: {type: string}
        class: {type: ["null", string], enum: [RV, PV, OV, null]}
        connected: {type: boolean, description: bound to an open vehicle WebSocket}
        stale: {type: boolean}
        ghost: {type: boolean, description: "silent for longer than tick.drop_after_ms and, by the expiry rule, standing still: kept as a stationary obstacle at its last reported position for up to tick.ghost_keep_ms after that report, or until it reports again or is deleted"}
        implausible: {type: boolean}
        report_seq: {type: integer}
        report_sent_at_ms: {type: integer}
        report_age_ms: {type: integer}
        reports_accepted: {type: integer}
        state:
          type: object
          required: [x_m, y_m, heading_rad, speed_mps, accel_mps2, steer_rad, kappa, length_m, width_m]
          properties:
            x_m: {type: number}
            y_m: {type: number}
            heading_rad: {type: number}
            speed_mps: {type: number}
            accel_mps2: {type: number}
            steer_rad: {type: number}
            kappa: {type: number}
            length_m: {type: ["null", number]}
            width_m: {type: ["null", number]}
          additionalProperties: false
        decision:
          oneOf:
            - type: "null"
            - $ref: "#/components/schemas/Decision"
      additionalProperties: false
    VehicleList:
      type: object
      required: [server_time_ms, vehicles]
      properties:
        server_time_ms: {type: integer}
        vehicles: {type: array, items: {$ref: "#/components/schemas/Vehicle"}}
      additionalProperties: false
    Timing:
      type: object
      required: [p50, p99, max]
      properties:
        p50: {type: number}
        p99: {type: number}
        max: {type: number}
    Status:
      type: object
      required: [version, protocol, uptime_s, server_time_ms, tick_period_ms, tick_rate_hz,
                 ticks_run, overruns, ticks_skipped, tick_errors, isolated_vehicles, budget_exhausted, mode,
                 mode_requested, vehicles, vehicles_per_class, vehicles_stale, solve_ms, tick_ms,
                 fallbacks, ready]
      properties:
        version: {type: string}
        protocol: {type: string}
        uptime_s: {type: number}
        server_time_ms: {type: integer}
        tick_period_ms: {type: integer}
        tick_rate_hz: {type: number}
        ticks_run: {type: integer}
        overruns: {type: integer, description: ticks that took longer than the period}
        ticks_skipped: {type: integer, description: tick instants skipped because the loop was late}
        tick_errors: {type: integer, description: ticks the engine refused (no decisions at all)}
        isolated_vehicles: {type: integer, description: 'vehicle-ticks left out because the engine could not use the vehicle''s data (it was told to brake; everyone else was decided)'}
        budget_exhausted: {type: integer}
        mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
        mode_requested: {type: ["null", string], enum: [fuzzy, noncooperative, grand, fcfs, signal, null]}
        vehicles: {type: integer}
        vehicles_per_class:
          type: object
          required: [RV, PV, OV]
          properties:
            RV: {type: integer}
            PV: {type: integer}
            OV: {type: integer}
        vehicles_stale: {type: integer}
        solve_ms: {$ref: "#/components/schemas/Timing"}
        tick_ms: {$ref: "#/components/schemas/Timing"}
        fallbacks:
          type: object
          required: [p_zero, noncooperative, safe_stop]
          properties:
            p_zero: {type: integer}
            noncooperative: {type: integer}
            safe_stop: {type: integer}
        ready: {type: boolean}
      additionalProperties: false
    Intersection:
      type: object
      description: the geometry the engine computed from the configuration
      required: [cz_half_m, decision_zone_radius_m, lane_width_m, lanes_per_arm, routes, conflict_points, shared_segments]
      properties:
        cz_half_m: {type: number}
        decision_zone_radius_m: {type: number}
        lane_width_m: {type: number}
        lanes_per_arm: {type: integer}
        routes:
          type: array
          items:
            type: object
            required: [id]
            properties:
              id: {type: string}
        conflict_points: {type: array, items: {type: object}}
        shared_segments: {type: array}
    ModeRequest:
      type: object
      required: [mode]
      properties:
        mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
      additionalProperties: false
    ModeAnswer:
      type: object
      required: [mode, previous, effective]
      properties:
        mode: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
        previous: {type: string, enum: [fuzzy, noncooperative, grand, fcfs, signal]}
        effective: {const: next_tick}
      additionalProperties: false
    Health:
      type: object
      required: [status]
      properties:
        status: {const: ok}
    Ready:
      type: object
      required: [ready]
      properties:
        ready: {type: boolean}
        reason: {type: string}
  responses:
    Problem:
      description: refused (RFC 9457)
      content:
        application/problem+json:
          schema: {$ref: "#/components/schemas/Problem"}
  parameters:
    VehicleId:
      name: id
      in: path
      required: true
      schema: {type: string, pattern: "^[A-Za-z0-9_.-]{1,64}$"}
paths:
  /v1/vehicles/{id}/state:
    post:
      summary: a state report; answers with the vehicle's latest decision
      description: |
        429 has three causes: `rate_limited` (more than `server.max_reports_per_s` for this
        vehicle), `too_many_vehicles` (the table holds `tick.max_vehicles`), and
        `too_many_vehicles_from_peer`: the report would add a vehicle for a client that already
        holds `server.max_vehicles_per_peer` of them (a client is the vehicle's JWT when it has
        one, otherwise the peer IP address). The client's vehicles already in the table keep
        reporting; a place frees when one of them leaves or expires. Over WebSocket the same
        refusals arrive as an `error` message.
      security: [{bearer: []}, {}]
      parameters:
        - $ref: "#/components/parameters/VehicleId"
        - name: wait
          in: query
          required: false
          description: "`next`: long-poll until the first decision computed from this report (or a newer one), at most server.long_poll_timeout_ms"
          schema: {const: next}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/StateReport"}
      responses:
        "200":
          description: accepted
          content:
            application/json:
              schema: {$ref: "#/components/schemas/StateAnswer"}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "403": {$ref: "#/components/responses/Problem"}
        "404": {$ref: "#/components/responses/Problem"}
        "408": {$ref: "#/components/responses/Problem"}
        "409": {$ref: "#/components/responses/Problem"}
        "413": {$ref: "#/components/responses/Problem"}
        "415": {$ref: "#/components/responses/Problem"}
        "422": {$ref: "#/components/responses/Problem"}
        "429": {$ref: "#/components/responses/Problem"}
        "503": {$ref: "#/components/responses/Problem"}
        "504": {$ref: "#/components/responses/Problem"}
  /v1/vehicles:
    get:
      summary: every known vehicle
      security: [{bearer: []}, {}]
      responses:
        "200":
          description: the vehicle table
          content:
            application/json:
              schema: {$ref: "#/components/schemas/VehicleList"}
        "401": {$ref: "#/components/responses/Problem"}
  /v1/vehicles/{id}:
    get:
      summary: one vehicle
      security: [{bearer: []}, {}]
      parameters:
        - $ref: "#/components/parameters/VehicleId"
      responses:
        "200":
          description: the vehicle
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Vehicle"}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "404": {$ref: "#/components/responses/Problem"}
    delete:
      summary: a vehicle leaves (the operator; or a vehicle token for a vehicle not on an open WebSocket)
      security: [{bearer: []}, {}]
      parameters:
        - $ref: "#/components/parameters/VehicleId"
      responses:
        "204": {description: removed}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "403": {$ref: "#/components/responses/Problem"}
        "404": {$ref: "#/components/responses/Problem"}
  /v1/status:
    get:
      summary: version, uptime, tick counters, vehicles per class, mode, solve time, fallbacks
      responses:
        "200":
          description: status
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Status"}
  /v1/intersection:
    get:
      summary: geometry (routes, conflict points, zones)
      responses:
        "200":
          description: the intersection
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Intersection"}
  /v1/mode:
    put:
      summary: change the game mode from the next tick on (admin token)
      security: [{bearer: []}, {}]
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/ModeRequest"}
      responses:
        "200":
          description: requested
          content:
            application/json:
              schema: {$ref: "#/components/schemas/ModeAnswer"}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "403": {$ref: "#/components/responses/Problem"}
        "408": {$ref: "#/components/responses/Problem"}
        "413": {$ref: "#/components/responses/Problem"}
        "415": {$ref: "#/components/responses/Problem"}
  /v1/ws:
    get:
      summary: the vehicle WebSocket (messages in asyncapi.yaml)
      description: |
        Checked in this order: the token (401), that the request is a WebSocket upgrade (400
        `not_a_websocket`, e.g. no `Upgrade: websocket`; 426 `upgrade_required` when the
        connection cannot be upgraded), shutdown (503 `shutting_down`), a place for one more
        WebSocket (503 `over_capacity`: `max_connections - reserved_connections` are open).
      security: [{bearer: []}, {}]
      responses:
        "101": {description: switching protocols}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "426": {$ref: "#/components/responses/Problem"}
        "503": {$ref: "#/components/responses/Problem"}
  /v1/ws/monitor:
    get:
      summary: the whole intersection each tick (messages in asyncapi.yaml)
      description: checked as /v1/ws, then the monitor count (503 `too_many_monitors`)
      security: [{bearer: []}, {}]
      responses:
        "101": {description: switching protocols}
        "400": {$ref: "#/components/responses/Problem"}
        "401": {$ref: "#/components/responses/Problem"}
        "426": {$ref: "#/components/responses/Problem"}
        "503": {$ref: "#/components/responses/Problem"}
  /:
    get:
      summary: "the live dashboard: one self-contained page that draws the intersection and its vehicles from /v1/intersection, /v1/vehicles (5 Hz) and /v1/status (1 Hz), sending a bearer token if one is entered"
      responses:
        "200":
          description: the page
          content:
            text/html:
              schema: {type: string}
  /metrics:
    get:
      summary: Prometheus text exposition (no vehicle ids as labels)
      responses:
        "200":
          description: metrics
          content:
            text/plain:
              schema: {type: string}
  /healthz:
    get:
      summary: liveness
      responses:
        "200":
          description: alive
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
  /readyz:
    get:
      summary: readiness (tick loop running and on time, not shutting down)
      responses:
        "200":
          description: ready
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
        "503":
          description: not ready
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
